#!/usr/bin/env python3
"""KISS-ICP (PyPI `kiss-icp`) on a KITTI-layout folder: writes poses and per-scan timings.

usage: kiss_icp_peer.py KITTI_DIR OUT_POSES OUT_JSON [--threads N] [--deskew on|off] [--kitti-correction on|off]
                        [--max-scans N] [--every N] [--layout kitti|xyzt]

--every N registers scans 0, N, 2N, ... only (10 Hz subsampled to keyframes).
--layout xyzt reads DIR/NNNNNN.bin as float32 x, y, z, time offset (what `ssil odometry --scans-out`
writes); the per-point times are passed to KISS-ICP as they are (its deskew normalises them).

Timing is measured around `register_frame` only (no file reading), as ours is.
Poses are the sensor (velodyne) pose in the frame of the first scan, KITTI 3x4 row-major.
"""
import glob
import json
import os
import sys
import time

import numpy as np


def arg(name, default):
    return sys.argv[sys.argv.index(name) + 1] if name in sys.argv else default


def main():
    d, out_poses, out_json = sys.argv[1], sys.argv[2], sys.argv[3]
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    cfg = KISSConfig()
    cfg.data.max_range = 100.0
    cfg.data.min_range = 0.5
    cfg.data.deskew = arg("--deskew", "off") == "on"
    cfg.mapping.voxel_size = cfg.data.max_range / 100.0
    cfg.registration.max_num_threads = int(arg("--threads", "2"))
    odom = KissICP(cfg)
    layout = arg("--layout", "kitti")
    files = sorted(glob.glob(os.path.join(d, "velodyne" if layout == "kitti" else "", "*.bin")))
    n = int(arg("--max-scans", str(len(files))))
    every = int(arg("--every", "1"))
    correct = arg("--kitti-correction", "off") == "on"
    if correct:
        from kiss_icp.pybind import kiss_icp_pybind
    times, poses = [], []
    for f in files[:n:every]:
        raw = np.fromfile(f, dtype=np.float32).reshape(-1, 4)
        pts = raw[:, :3].astype(np.float64)
        if correct:
            # KISS-ICP's own KITTI loader correction: 0.205 deg about p x z.
            pts = np.asarray(kiss_icp_pybind._correct_kitti_scan(kiss_icp_pybind._Vector3dVector(pts)))
        if layout == "kitti":
            # Per-point times from the azimuth, as KISS-ICP's own KITTI loader derives them.
            yaw = -np.arctan2(pts[:, 1], pts[:, 0])
            ts = 0.5 * (yaw / np.pi + 1.0)
        else:
            ts = raw[:, 3].astype(np.float64)
        t0 = time.perf_counter()
        odom.register_frame(pts, ts)
        times.append(time.perf_counter() - t0)
        poses.append(odom.last_pose.copy())
    with open(out_poses, "w") as fh:
        for p in poses:
            fh.write(" ".join(f"{v:.9e}" for v in p[:3, :4].reshape(-1)) + "\n")
    steady = times[1:] if len(times) > 1 else times
    with open(out_json, "w") as fh:
        json.dump({"scans": len(poses), "deskew": cfg.data.deskew, "kitti_correction": correct, "every": every, "threads": cfg.registration.max_num_threads,
                   "median_time_ms": 1000 * float(np.median(steady)), "mean_time_ms": 1000 * float(np.mean(steady)),
                   "times_ms": [1000 * t for t in times]}, fh)


if __name__ == "__main__":
    main()
