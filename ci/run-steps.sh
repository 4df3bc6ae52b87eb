#!/usr/bin/env bash
# Runs `make STEP` for each step in order, timing each; at the first failure it says which
# step failed and which did not run, and exits with that step's code. Used by `make test`.
set -uo pipefail
steps=("$@")
passed=()
for i in "${!steps[@]}"; do
  step=${steps[$i]}
  echo "==== make test: step '$step' ($((i + 1))/${#steps[@]}, $(date +%T))"
  start=$SECONDS
  make --no-print-directory "$step"
  code=$?
  if [ $code -ne 0 ]; then
    not_run=("${steps[@]:$((i + 1))}")
    echo "==== make test FAILED at step '$step' (exit $code, after $((SECONDS - start)) s)" >&2
    echo "     passed: ${passed[*]:-none}" >&2
    echo "     not run: ${not_run[*]:-none}" >&2
    exit $code
  fi
  passed+=("$step")
  echo "==== step '$step' passed in $((SECONDS - start)) s"
done
echo "==== make test: all ${#steps[@]} steps passed: ${steps[*]}"
