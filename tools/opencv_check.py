#!/usr/bin/env python3
"""Reads an `srecal export --format opencv` file with OpenCV itself and compares it with
the calibration document it came from: K, the ray map through cv2.undistortPoints (200
iterations) against srecal's model on a 4-px grid, and R, T against the document's stereo
rotation and baseline. Needs opencv-python-headless (not a build or test dependency):

    python3 -m venv /tmp/cv && /tmp/cv/bin/pip install opencv-python-headless
    srecal export calibration.json --format opencv --width 640 --height 480 --out /tmp/x
    /tmp/cv/bin/python tools/opencv_check.py calibration.json /tmp/x/stereo_opencv.yaml
"""
import json
import sys

import cv2
import numpy as np


def main(doc_path, yaml_path):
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
    b = np.array(doc["stereo"]["baseline_m"])
    print(f"R - C_rl^T: {np.abs(R - c_rl.T).max():.1e}; T + R b: {np.abs(T + R @ b).max():.1e}")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
