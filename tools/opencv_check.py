#!/usr/bin/env python3
"""Reads an `srecal export --format opencv` file with OpenCV itself and compares it with
the calibration document it came from: K, the ray map through cv2.undistortPoints (200
iterations) against srecal's model on a 4-px grid, and R, T against the document's stereo
rotation and baseline. With the folder of an `srecal export --format ros` as a third
argument, its rectification against cv2.stereoRectify's (R1, R2) and the rows OpenCV
rectifies with its R and P (random points through cv2.projectPoints, then
cv2.undistortPoints with each camera's R, P). Needs opencv-python-headless and pyyaml (not
build or test dependencies):

    python3 -m venv /tmp/cv && /tmp/cv/bin/pip install opencv-python-headless pyyaml
    srecal export calibration.json --format opencv --width 640 --height 480 --out /tmp/x
    srecal export calibration.json --format ros --width 640 --height 480 --out /tmp/r
    /tmp/cv/bin/python tools/opencv_check.py calibration.json /tmp/x/stereo_opencv.yaml /tmp/r
"""
import json
import sys

import cv2
import numpy as np


def ros_check(fs, ros_dir, w, h):
    import yaml

    cams = [yaml.safe_load(open(f"{ros_dir}/{n}.yaml")) for n in ("left", "right")]
    m = lambda c, k, r, n: np.array(c[k]["data"], float).reshape(r, n)
    Rs = [m(c, "rectification_matrix", 3, 3) for c in cams]
    Ps = [m(c, "projection_matrix", 3, 4) for c in cams]
    K1, D1, K2, D2 = (fs.getNode(k).mat() for k in ("K1", "D1", "K2", "D2"))
    R, T = fs.getNode("R").mat(), fs.getNode("T").mat()
    R1, R2, P1, P2, *_ = cv2.stereoRectify(
        K1, D1, K2, D2, (w, h), R, T, flags=cv2.CALIB_ZERO_DISPARITY, alpha=-1
    )
    print(
        f"ROS R1, R2 - stereoRectify's: {np.abs(Rs[0] - R1).max():.1e}, {np.abs(Rs[1] - R2).max():.1e}; "
        f"Tx/f' {Ps[1][0, 3] / Ps[1][0, 0]:.6f} (stereoRectify's {P2[0, 3] / P2[0, 0]:.6f})"
    )
    rng = np.random.default_rng(7)
    X = np.stack([rng.uniform(-8, 8, 4000), rng.uniform(-6, 6, 4000), rng.uniform(4, 30, 4000)], 1)
    pl, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K1, D1)
    pr, _ = cv2.projectPoints(X, cv2.Rodrigues(R)[0], T, K2, D2)
    pl, pr = pl.reshape(-1, 2), pr.reshape(-1, 2)
    inside = lambda p: (p[:, 0] >= 0) & (p[:, 1] >= 0) & (p[:, 0] <= w - 1) & (p[:, 1] <= h - 1)
    keep = inside(pl) & inside(pr)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    rect = [
        cv2.undistortPoints(p[keep].reshape(-1, 1, 2), K, D, R=Ri, P=Pi[:, :3], criteria=crit).reshape(-1, 2)
        for p, K, D, Ri, Pi in [(pl, K1, D1, Rs[0], Ps[0]), (pr, K2, D2, Rs[1], Ps[1])]
    ]
    rows = np.abs(rect[0][:, 1] - rect[1][:, 1])
    z = (X[keep] @ Rs[0].T)[:, 2]
    disp = np.abs(rect[0][:, 0] - rect[1][:, 0] + Ps[1][0, 3] / z)
    print(
        f"OpenCV rectifies {keep.sum()} points with the ROS R, P: row difference max {rows.max():.2e} px, "
        f"disparity - f'B/Z max {disp.max():.2e} px"
    )


def main(doc_path, yaml_path, ros_dir=None):
    doc = json.load(open(doc_path))
    fs = cv2.FileStorage(yaml_path, cv2.FILE_STORAGE_READ)
    if not fs.isOpened():
        sys.exit(f"{yaml_path}: OpenCV cannot read it")
    w, h = int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real())
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    for cam, kn, dn in [("left", "K1", "D1"), ("right", "K2", "D2")]:
        K, D, c = fs.getNode(kn).mat(), fs.getNode(dn).mat(), doc[cam]
        us, vs = np.meshgrid(np.arange(0, w, 4) + 1.5, np.arange(0, h, 4) + 1.5)
        p = np.stack([us.ravel(), vs.ravel()], 1)
        # conventions.md: ideal = (p - c)(1 - k1 r² - k2 r⁴ - k3 r⁶), r on observed pixels
        d = p - [c["cx"], c["cy"]]
        r2 = (d**2).sum(1)
        ours = d * (1 - c["k1"] * r2 - c["k2"] * r2**2 - c["k3"] * r2**3)[:, None] / c["f"]
        theirs = cv2.undistortPoints(p.reshape(-1, 1, 2), K, D, criteria=crit).reshape(-1, 2)
        e = np.linalg.norm(ours - theirs, axis=1) * c["f"]
        print(
            f"{cam}: K f {K[0, 0]:.4f} (document {c['f']:.4f}), c {K[0, 2]:.4f} {K[1, 2]:.4f}; "
            f"ray map against srecal's: RMS {np.sqrt((e**2).mean()):.4f} px, max {e.max():.4f} px"
        )
    R, T = fs.getNode("R").mat(), fs.getNode("T").mat().ravel()
    c_rl, _ = cv2.Rodrigues(np.radians(doc["stereo"]["rotation_right_to_left"]["rotvec_deg"]))
    # the export writes the metric baseline once step 2 has a scale
    b = np.array(doc["stereo"]["baseline_m"]) * ((doc.get("system") or {}).get("scale") or 1.0)
    print(f"R - C_rl^T: {np.abs(R - c_rl.T).max():.1e}; T + R b: {np.abs(T + R @ b).max():.1e}")
    if ros_dir:
        ros_check(fs, ros_dir, w, h)


if __name__ == "__main__":
    if len(sys.argv) not in (3, 4):
        sys.exit(__doc__)
    main(*sys.argv[1:])
