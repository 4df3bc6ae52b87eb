// pcsa-link's live map: the estimator's own API, nothing from elsewhere.
// The pose arrives as a server-sent event stream (read with fetch, so a read token can be sent);
// the map, the trajectory and the stats are polled twice a second.
"use strict";

const view = {
  robot: null,
  pose: null,
  landmarks: [],
  suspects: new Set(), // ids whose observations keep failing the χ² gate
  trajectory: [],
  smoothed: [],
  truth: [],
  particles: [],
  stats: null,
  poseEvents: 0,
  dirty: true,
};
window.pcsaView = view; // read by the browser tests

function headers() {
  const token = sessionStorage.getItem("pcsa-token");
  return token ? { Authorization: `Bearer ${token}` } : {};
}

async function getJSON(path) {
  const response = await fetch(path, { headers: headers() });
  if (response.status === 401) {
    const token = window.prompt("This estimator needs its read token:");
    if (token) sessionStorage.setItem("pcsa-token", token);
    throw new Error("401");
  }
  if (!response.ok) throw new Error(`${path}: ${response.status}`);
  return response.json();
}

function setBadge(text, kind) {
  const badge = document.getElementById("connection");
  badge.textContent = text;
  badge.className = `badge ${kind}`;
}

// -- the pose stream ------------------------------------------------------------------------
let streamAbort = null;

async function streamPose(robot) {
  if (streamAbort) streamAbort.abort();
  const abort = new AbortController();
  streamAbort = abort;
  while (!abort.signal.aborted) {
    try {
      const path = `robots/${encodeURIComponent(robot)}/pose/stream`;
      const response = await fetch(path, { headers: headers(), signal: abort.signal });
      if (!response.ok) throw new Error(`${response.status}`);
      setBadge("live", "live");
      const reader = response.body.getReader();
      const decoder = new TextDecoder();
      let buffer = "";
      for (;;) {
        const { value, done } = await reader.read();
        if (done) break;
        buffer += decoder.decode(value, { stream: true });
        let end;
        while ((end = buffer.indexOf("\n\n")) >= 0) {
          const event = buffer.slice(0, end);
          buffer = buffer.slice(end + 2);
          const data = event.split("\n").filter((l) => l.startsWith("data:"));
          if (data.length) onPose(JSON.parse(data.map((l) => l.slice(5)).join("\n")));
        }
      }
    } catch (error) {
      if (abort.signal.aborted) return;
      setBadge("reconnecting…", "lost");
    }
    await new Promise((resolve) => setTimeout(resolve, 1000));
  }
}

function onPose(pose) {
  view.pose = pose;
  view.poseEvents += 1;
  view.dirty = true;
  const rows = {
    x: `${pose.x.toFixed(2)} m`,
    y: `${pose.y.toFixed(2)} m`,
    heading: `${((pose.heading * 180) / Math.PI).toFixed(1)}°`,
    "σ position": `${Math.sqrt(pose.covariance[0][0] + pose.covariance[1][1]).toFixed(2)} m`,
    "telemetry time": `${pose.stamp.toFixed(1)} s`,
    age: pose.age == null ? "—" : `${(pose.age * 1000).toFixed(0)} ms`,
  };
  fill("pose", rows);
}

function fill(id, rows) {
  const list = document.getElementById(id);
  list.replaceChildren(
    ...Object.entries(rows).flatMap(([key, value]) => {
      const dt = document.createElement("dt");
      const dd = document.createElement("dd");
      dt.textContent = key;
      dd.textContent = value;
      dd.dataset.field = key;
      return [dt, dd];
    }),
  );
}

// -- polling --------------------------------------------------------------------------------
async function poll() {
  try {
    const robots = await getJSON("robots");
    const select = document.getElementById("robot");
    const ids = robots.map((r) => r.robot_id);
    if (ids.join() !== [...select.options].map((o) => o.value).join()) {
      select.replaceChildren(...ids.map((id) => new Option(id, id, false, id === view.robot)));
    }
    if (!view.robot && ids.length) choose(ids[0]);
    if (view.robot) await pollRobot(view.robot);
  } catch (error) {
    setBadge("estimator unreachable", "lost");
  }
}

async function pollRobot(robot) {
  const base = `robots/${encodeURIComponent(robot)}`;
  const since = view.trajectory.length ? view.trajectory[view.trajectory.length - 1][0] : 0;
  const [map, trajectory, stats] = await Promise.all([
    getJSON(`${base}/map`),
    getJSON(`${base}/trajectory?since=${since}&max_points=100000`),
    getJSON(`${base}/stats`),
  ]);
  if (robot !== view.robot) return;
  view.landmarks = map.landmarks;
  view.suspects = new Set((map.suspect_landmarks || []).map((s) => s.landmark_id));
  const fresh = trajectory.poses.filter((p) => !view.trajectory.length || p[0] > since);
  view.trajectory.push(...fresh);
  view.stats = stats;
  if (stats.smoothed) {
    view.smoothed = (await getJSON(`${base}/trajectory?kind=smoothed&max_points=100000`)).poses;
  }
  if (stats.has_truth) {
    view.truth = (await getJSON(`${base}/trajectory?kind=truth&max_points=20000`)).poses;
  }
  if (stats.particles > 1) view.particles = (await getJSON(`${base}/particles`)).particles;
  const lost = Object.values(stats.messages).reduce((sum, s) => sum + s.lost, 0);
  const state = document.getElementById("state");
  state.textContent = stats.robot_state ? stats.robot_state.replace("_", " ") : "no status";
  state.className = `badge state-${stats.robot_state || "unknown"}`;
  const quality = stats.link_quality == null ? "—" : `${Math.round(100 * stats.link_quality)}%`;
  document.getElementById("link").textContent = `command link ${quality}`;
  fill("stats", {
    algorithm: stats.algorithm,
    particles: String(stats.particles),
    "N_eff": stats.effective_sample_size == null ? "—" : stats.effective_sample_size.toFixed(1),
    landmarks: String(map.landmarks.length),
    "gate: rejected / suspect": `${map.rejected_observations || 0} / ${view.suspects.size}`,
    "update p50 / p99": `${fmt(stats.update_latency_ms.p50)} / ${fmt(stats.update_latency_ms.p99)} ms`,
    "real-time factor": stats.real_time_factor == null ? "—" : `${stats.real_time_factor.toFixed(0)}×`,
    "messages lost": String(lost),
    "bridged steps": String(stats.bridged_steps),
  });
  view.dirty = true;
}

function fmt(value) {
  return value == null ? "—" : value.toFixed(2);
}

function choose(robot) {
  view.robot = robot;
  view.trajectory = [];
  view.smoothed = [];
  view.truth = [];
  view.particles = [];
  view.landmarks = [];
  view.suspects = new Set();
  view.pose = null;
  view.dirty = true;
  document.getElementById("robot").value = robot;
  streamPose(robot);
}

// -- drawing --------------------------------------------------------------------------------
function bounds() {
  const xs = [];
  const ys = [];
  for (const lm of view.landmarks) xs.push(lm.x), ys.push(lm.y);
  for (const p of view.trajectory) xs.push(p[1]), ys.push(p[2]);
  if (view.pose) xs.push(view.pose.x), ys.push(view.pose.y);
  if (!xs.length) return { x0: -10, x1: 10, y0: -10, y1: 10 };
  const pad = 5;
  return {
    x0: Math.min(...xs) - pad,
    x1: Math.max(...xs) + pad,
    y0: Math.min(...ys) - pad,
    y1: Math.max(...ys) + pad,
  };
}

function ellipse(ctx, toScreen, scale, x, y, cov, colour) {
  // the 2σ ellipse of a 2×2 covariance: its eigenvectors and the roots of its eigenvalues
  const [a, b, c] = [cov[0][0], cov[0][1], cov[1][1]];
  const mean = (a + c) / 2;
  const spread = Math.sqrt(((a - c) / 2) ** 2 + b * b);
  const major = Math.sqrt(Math.max(mean + spread, 0));
  const minor = Math.sqrt(Math.max(mean - spread, 0));
  const angle = 0.5 * Math.atan2(2 * b, a - c);
  const [sx, sy] = toScreen(x, y);
  ctx.beginPath();
  ctx.ellipse(sx, sy, Math.max(2 * major * scale, 1), Math.max(2 * minor * scale, 1), -angle, 0, 2 * Math.PI);
  ctx.strokeStyle = colour;
  ctx.stroke();
}

function path(ctx, toScreen, points, colour, width) {
  if (points.length < 2) return;
  ctx.beginPath();
  points.forEach((p, i) => {
    const [sx, sy] = toScreen(p[1], p[2]);
    if (i === 0) ctx.moveTo(sx, sy);
    else ctx.lineTo(sx, sy);
  });
  ctx.strokeStyle = colour;
  ctx.lineWidth = width;
  ctx.stroke();
  ctx.lineWidth = 1;
}

function draw() {
  requestAnimationFrame(draw);
  if (!view.dirty) return;
  view.dirty = false;
  const canvas = document.getElementById("map");
  const ratio = window.devicePixelRatio || 1;
  canvas.width = canvas.clientWidth * ratio;
  canvas.height = canvas.clientHeight * ratio;
  const ctx = canvas.getContext("2d");
  ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
  const w = canvas.clientWidth;
  const h = canvas.clientHeight;
  ctx.clearRect(0, 0, w, h);
  const box = bounds();
  const scale = Math.min(w / (box.x1 - box.x0), h / (box.y1 - box.y0));
  const ox = (w - scale * (box.x1 - box.x0)) / 2;
  const oy = (h - scale * (box.y1 - box.y0)) / 2;
  const toScreen = (x, y) => [ox + (x - box.x0) * scale, h - oy - (y - box.y0) * scale];
  ctx.strokeStyle = "#eef0f3"; // a 10 m grid
  for (let gx = Math.ceil(box.x0 / 10) * 10; gx <= box.x1; gx += 10) {
    const [sx] = toScreen(gx, 0);
    ctx.beginPath(), ctx.moveTo(sx, 0), ctx.lineTo(sx, h), ctx.stroke();
  }
  for (let gy = Math.ceil(box.y0 / 10) * 10; gy <= box.y1; gy += 10) {
    const [, sy] = toScreen(0, gy);
    ctx.beginPath(), ctx.moveTo(0, sy), ctx.lineTo(w, sy), ctx.stroke();
  }
  ctx.setLineDash([4, 4]);
  path(ctx, toScreen, view.truth, "#98a2b3", 1.5);
  ctx.setLineDash([]);
  ctx.fillStyle = "rgba(102, 112, 133, 0.5)";
  for (const p of view.particles) {
    const [sx, sy] = toScreen(p[0], p[1]);
    ctx.fillRect(sx - 1, sy - 1, 2, 2);
  }
  path(ctx, toScreen, view.smoothed, "#e377c2", 2);
  path(ctx, toScreen, view.trajectory, "#1f77b4", 1.5);
  for (const lm of view.landmarks) {
    const [sx, sy] = toScreen(lm.x, lm.y);
    ctx.fillStyle = "#d62728";
    ctx.beginPath(), ctx.arc(sx, sy, 2.5, 0, 2 * Math.PI), ctx.fill();
    ellipse(ctx, toScreen, scale, lm.x, lm.y, lm.covariance, "rgba(214, 39, 40, 0.6)");
    if (view.suspects.has(lm.id)) {
      ctx.strokeStyle = "#ff7f0e";
      ctx.lineWidth = 2;
      ctx.strokeRect(sx - 7, sy - 7, 14, 14);
      ctx.lineWidth = 1;
    }
  }
  const pose = view.pose;
  if (pose) {
    ellipse(ctx, toScreen, scale, pose.x, pose.y, pose.covariance, "rgba(44, 160, 44, 0.8)");
    const [sx, sy] = toScreen(pose.x, pose.y);
    ctx.save();
    ctx.translate(sx, sy);
    ctx.rotate(-pose.heading);
    ctx.fillStyle = "#2ca02c";
    ctx.beginPath(), ctx.moveTo(10, 0), ctx.lineTo(-6, 5), ctx.lineTo(-6, -5), ctx.closePath(), ctx.fill();
    ctx.restore();
  }
}

// -- the link: its outage state, polled four times a second, and the control ---------------
let linkUrl = null;

async function pollLink() {
  try {
    if (linkUrl === null) linkUrl = (await getJSON("stats")).link_url || "";
    if (!linkUrl) return;
    const response = await fetch(`${linkUrl}/links/uplink/outage`);
    const outage = await response.json();
    const badge = document.getElementById("uplink");
    badge.hidden = !outage.active;
    badge.textContent = `command link cut: ${outage.remaining.toFixed(1)} s left`;
  } catch (error) {
    linkUrl = null; // asked again next time
  }
}

// -- the link control: the link's own API, with its own token -----------------------------
async function cutLink(event) {
  event.preventDefault();
  const result = document.getElementById("outage-result");
  const seconds = Number(document.getElementById("outage-seconds").value);
  try {
    const service = await getJSON("stats");
    if (!service.link_url) throw new Error("this estimator was not told the link API's URL");
    const send = (token) =>
      fetch(`${service.link_url}/links/uplink/outage`, {
        method: "POST",
        headers: {
          "content-type": "application/json",
          ...(token ? { Authorization: `Bearer ${token}` } : {}),
        },
        body: JSON.stringify({ seconds }),
      });
    let response = await send(sessionStorage.getItem("pcsa-link-token"));
    if (response.status === 401) {
      const token = window.prompt("The link API needs its token:");
      if (token) sessionStorage.setItem("pcsa-link-token", token);
      response = await send(token);
    }
    const body = await response.json();
    result.textContent = response.ok
      ? `command link cut for ${seconds} s`
      : `refused (${response.status}): ${JSON.stringify(body.detail)}`;
  } catch (error) {
    result.textContent = `not sent: ${error.message}`;
  }
}

document.getElementById("outage").addEventListener("submit", cutLink);
document.getElementById("robot").addEventListener("change", (e) => choose(e.target.value));
window.addEventListener("resize", () => (view.dirty = true));
requestAnimationFrame(draw);
poll();
setInterval(poll, 500);
setInterval(pollLink, 250);
