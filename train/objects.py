"""Training objects: the procedurally generated `random_urdfs` meshes of the pybullet wheel.

None of them is a benchmark part (the bench holds fasteners, a gear, a bracket, fandisk, joint,
duck and a drill), so the shipped network is evaluated on parts it never saw. The wheel is only
downloaded (pip download, no install): the meshes are plain OBJ files scaled by their URDF.

    python objects.py --out DATA/objects --first 0 --count 1000

writes DATA/objects/<nnn>.obj in metres and objects.txt listing them (id, source, scale).
"""
import argparse
import glob
import os
import re
import subprocess
import sys
import tempfile
import zipfile

PYBULLET = "pybullet==3.2.7"


def wheel_path(cache):
    found = glob.glob(os.path.join(cache, "pybullet-*.whl"))
    if found:
        return found[0]
    os.makedirs(cache, exist_ok=True)
    subprocess.check_call([sys.executable, "-m", "pip", "download", "-q", "--no-deps", PYBULLET, "-d", cache])
    return glob.glob(os.path.join(cache, "pybullet-*.whl"))[0]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--cache", default=os.path.join(tempfile.gettempdir(), "focusreg-pybullet"))
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--count", type=int, default=1000)
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    listing = []
    with zipfile.ZipFile(wheel_path(a.cache)) as z:
        for k in range(a.first, a.first + a.count):
            base = f"pybullet_data/random_urdfs/{k:03d}/{k:03d}"
            urdf = z.read(base + ".urdf").decode()
            m = re.search(r'scale="([0-9.eE+-]+) ([0-9.eE+-]+) ([0-9.eE+-]+)"', urdf)
            sx, sy, sz = (float(v) for v in m.groups()) if m else (1.0, 1.0, 1.0)
            out = []
            for line in z.read(base + ".obj").decode().splitlines():
                if line.startswith("v "):
                    x, y, zz = (float(v) for v in line.split()[1:4])
                    out.append(f"v {x * sx:.7f} {y * sy:.7f} {zz * sz:.7f}")
                elif line.startswith("f "):
                    out.append(line)
            path = os.path.join(a.out, f"urdf{k:03d}.obj")
            with open(path, "w") as f:
                f.write("\n".join(out) + "\n")
            listing.append(f"urdf{k:03d}\tpybullet_data/random_urdfs/{k:03d}/{k:03d}.obj\tscale {sx:g} {sy:g} {sz:g}")
    with open(os.path.join(a.out, "objects.txt"), "w") as f:
        f.write("\n".join(listing) + "\n")
    print(f"{len(listing)} objects in {a.out}")


if __name__ == "__main__":
    main()
