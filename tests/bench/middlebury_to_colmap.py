#!/usr/bin/env python3
"""Middlebury multi-view camera file (`*_par.txt`) -> COLMAP text model for `piazza evaluate`.

Each line of the par file is `name k11..k33 r11..r33 t1 t2 t3` with P = K [R t]. The model
written has one PINHOLE camera per image (640 x 480, as the Middlebury rings are), the
images' poses (cam_from_world) and no points:

    tests/bench/middlebury_to_colmap.py templeSR_par.txt REF [NAME_PREFIX]
    piazza evaluate --model OUT/sparse --reference REF

NAME_PREFIX is put before each image name, to match the names of the model compared (they
are relative to the parent of the folder given to `piazza reconstruct --images`).
"""
import math
import os
import sys


def quaternion(r):
    """Rotation matrix (rows) -> unit quaternion (w, x, y, z)."""
    trace = r[0][0] + r[1][1] + r[2][2]
    if trace > 0:
        s = math.sqrt(trace + 1.0) * 2
        return (0.25 * s, (r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s)
    i = max(range(3), key=lambda k: r[k][k])
    j, k = (i + 1) % 3, (i + 2) % 3
    s = math.sqrt(1.0 + r[i][i] - r[j][j] - r[k][k]) * 2
    q = [0.0] * 4
    q[0] = (r[k][j] - r[j][k]) / s
    q[1 + i] = 0.25 * s
    q[1 + j] = (r[j][i] + r[i][j]) / s
    q[1 + k] = (r[k][i] + r[i][k]) / s
    return tuple(q)


def main():
    if len(sys.argv) not in (3, 4):
        sys.exit(__doc__)
    par, out = sys.argv[1], sys.argv[2]
    prefix = sys.argv[3] if len(sys.argv) == 4 else ""
    os.makedirs(out, exist_ok=True)
    cameras, images = [], []
    with open(par) as f:
        lines = f.read().split("\n")[1:]  # The first line is the count.
    for line in lines:
        fields = line.split()
        if not fields:
            continue
        if len(fields) != 22:
            sys.exit(f"{par}: a line with {len(fields)} fields, not 22: {line[:60]}")
        n = len(images) + 1
        k = list(map(float, fields[1:10]))
        r = list(map(float, fields[10:19]))
        t = list(map(float, fields[19:22]))
        cameras.append(f"{n} PINHOLE 640 480 {k[0]} {k[4]} {k[2]} {k[5]}")
        w, x, y, z = quaternion([r[0:3], r[3:6], r[6:9]])
        images.append(f"{n} {w} {x} {y} {z} {t[0]} {t[1]} {t[2]} {n} {prefix}{fields[0]}\n")
    with open(os.path.join(out, "cameras.txt"), "w") as f:
        f.write("\n".join(cameras) + "\n")
    with open(os.path.join(out, "images.txt"), "w") as f:
        f.write("\n".join(images) + "\n")
    open(os.path.join(out, "points3D.txt"), "w").close()
    print(f"{len(images)} images -> {out}")


if __name__ == "__main__":
    main()
