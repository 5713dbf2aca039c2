#!/usr/bin/env python3
"""Uploads a CAD model, registers a scene and prints every instance as JSON lines.

    register_scene.py --server 127.0.0.1:50051 --model-id part --model-file part.stl \
        --scene scene.ply [--points scene.xyzf32] [--units mm] [--camera-pose 16 numbers] \
        [--camera-id cell1]

With --points, the same scene is also sent as a numpy array (packed float32 x, y, z). With
--camera-id, the camera pose and units are stored as that named camera and the file is sent
once more naming it instead.
"""

import argparse
import json
import os

import numpy as np

from focusreg_client import Client


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--server", default="127.0.0.1:50051")
    ap.add_argument("--api-key", default=os.environ.get("FOCUSREG_API_KEY"))
    ap.add_argument("--model-id", required=True)
    ap.add_argument("--model-file", required=True)
    ap.add_argument("--model-units", default="m")
    ap.add_argument("--scene", required=True, help="PLY / PCD / XYZ scene file")
    ap.add_argument("--points", help="the scene as packed little-endian float32 xyz, sent as a numpy array")
    ap.add_argument("--units", default="m")
    ap.add_argument("--camera-pose", type=float, nargs=16, help="camera -> robot base, row-major")
    ap.add_argument("--sort", default="")
    ap.add_argument("--camera-id", help="store the camera pose and units as this named camera and use it")
    a = ap.parse_args()

    with Client(a.server, api_key=a.api_key) as client:
        model = client.upload_model(a.model_id, a.model_file, units=a.model_units)
        print(json.dumps({"model": model.id, "version": model.version, "status": model.status,
                          "diameter_m": model.diameter_m, "symmetries": len(model.symmetries)}))
        camera_pose = None if a.camera_pose is None else np.array(a.camera_pose).reshape(4, 4)
        scenes = [("file", {"file": a.scene})]
        if a.points:
            scenes.append(("numpy", {"points": np.fromfile(a.points, dtype="<f4").reshape(-1, 3)}))
        calibration = [{"units": a.units, "camera_pose": camera_pose}] * len(scenes)
        if a.camera_id:
            client.put_camera(a.camera_id, pose=camera_pose, units=a.units)
            scenes.append(("camera", {"file": a.scene}))
            calibration.append({"camera": a.camera_id})
        for (source, scene), frame in zip(scenes, calibration):
            r = client.register(a.model_id, sort=a.sort, **frame, **scene)
            for inst in r.instances:
                print(json.dumps({"source": source, "frame": r.frame, "units": r.units, "model_id": inst.model_id,
                                  "confidence": round(inst.confidence, 4), "pose": inst.pose.reshape(16).tolist(),
                                  "center": inst.center.tolist()}))
            print(json.dumps({"source": source, "instances": len(r.instances), "total_ms": r.timing_ms["total"],
                              "warnings": r.warnings, "camera": r.camera}))


if __name__ == "__main__":
    main()
