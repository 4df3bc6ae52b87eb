"""SLAM estimators behind one interface (``interface.SLAMFilter``), particle filter or not.

interface.py       what every estimator offers; the pose estimate, the update report
config.py          FastSLAM's configuration: proposal, move step, resampling, association
fastslam.py        FastSLAM 1.0 / 2.0 and their PCSA, GFA and resample-move variants
proposals.py       where FastSLAM draws each particle's pose from (returns the draw)
landmarks.py       every particle's landmark map, and data association against it
ekf_slam.py        EKF-SLAM (Bailey's ``ekfslam``)
smoother.py        iSAM2 on a factor graph (GTSAM)
dead_reckoning.py  the controls integrated, the scans unused
"""
