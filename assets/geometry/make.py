"""Makes the two example clouds of assets/geometry (run from anywhere: `python make.py`).

template.ply: 1024 points sampled uniformly by area on a box 1 x 0.6 x 0.4;
target.ply: 1024 points on the same box tapered towards the top and bent along x.
Both are moved into the canonical frame (bounding-box centre at the origin, diagonal 1).
"""

from pathlib import Path

import numpy as np

import godeform

HERE = Path(__file__).resolve().parent


def subdivided_box(size, cells=8):
    """A closed box mesh with every face split into cells x cells quads (two triangles each)."""
    vertices, faces = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            u, v = [a for a in range(3) if a != axis]
            base = len(vertices)
            for i in range(cells + 1):
                for j in range(cells + 1):
                    p = np.zeros(3)
                    p[axis] = sign * size[axis] / 2
                    p[u] = (i / cells - 0.5) * size[u]
                    p[v] = (j / cells - 0.5) * size[v]
                    vertices.append(p)
            for i in range(cells):
                for j in range(cells):
                    a = base + i * (cells + 1) + j
                    b, c, d = a + 1, a + cells + 1, a + cells + 2
                    quad = [[a, c, b], [b, c, d]] if sign > 0 else [[a, b, c], [b, d, c]]
                    faces.extend(quad)
    return np.asarray(vertices, np.float32), np.asarray(faces, np.uint32)


def taper_and_bend(v):
    out = v.copy()
    scale = 1.0 - 0.5 * (v[:, 1] + 0.3)  # narrower towards the top (y up)
    out[:, 0] *= scale
    out[:, 2] *= scale
    out[:, 1] += 0.4 * v[:, 0] ** 2  # bend along x
    return out


def main():
    vertices, faces = subdivided_box((1.0, 0.6, 0.4))
    for name, verts, seed in (("template", vertices, 1), ("target", taper_and_bend(vertices), 2)):
        points, normals, _ = godeform.sample_surface(np.ascontiguousarray(verts, np.float32), faces, 1024, seed)
        points, _, _ = godeform.normalize(points)
        godeform.write_ply(HERE / f"{name}.ply", points, normals=normals, encoding="ascii")
        print(f"wrote {name}.ply")


if __name__ == "__main__":
    main()
