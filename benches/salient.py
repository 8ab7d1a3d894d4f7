"""Salient-object network benchmark: godeform's U-2-Net (its own interpreter of the ONNX
file on the CPU backend) against onnxruntime, on the same input in the same run.

    python benches/salient.py [--threads 2] [--repeats 5]

Rows: the network alone on the normalised 320 x 320 input of a photo
(assets/photos/coffee.png), and the whole mask (resize, network, resize back:
``godeform deform --mask auto``'s step) against rembg's steps on onnxruntime (Pillow's
resizes); the small network, and the large one when scripts/setup.sh --large-mask has
fetched it. Times are the best of --repeats after a warm-up, both sides on --threads
threads (godeform's through RAYON_NUM_THREADS, set before it loads). Prints a Markdown
table with the ratio (onnxruntime / godeform: above 1, godeform is faster).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def best(f, repeats):
    f()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    os.environ["RAYON_NUM_THREADS"] = str(args.threads)
    import numpy as np
    import onnxruntime as ort
    from PIL import Image

    sys.path.insert(0, str(ROOT / "tests" / "python"))
    from test_salient import rembg_input, rembg_soft_mask

    from godeform import _native

    photo = Image.open(ROOT / "assets" / "photos" / "coffee.png").convert("RGB")
    pixels = np.array(photo)
    x = rembg_input(photo)
    print(f"| network | step | godeform (s) | onnxruntime (s) | ratio |\n|---|---|---:|---:|---:|")
    for name in ("u2netp.onnx", "u2net.onnx"):
        path = ROOT / "assets" / "salient" / name
        if not path.exists():
            print(f"| {name} | (not fetched) | | | |")
            continue
        net = _native.SalientNet(str(path), "cpu")
        options = ort.SessionOptions()
        options.intra_op_num_threads = args.threads
        options.inter_op_num_threads = 1
        sess = ort.InferenceSession(str(path), options)
        feed = {sess.get_inputs()[0].name: x.transpose(2, 0, 1)[None]}
        rows = [
            ("network, 320 x 320", lambda: net.run(x), lambda: sess.run(None, feed)),
            (f"mask of a {photo.width} x {photo.height} photo", lambda: net.soft_mask(pixels),
             lambda: rembg_soft_mask(sess, photo)),
        ]
        for step, ours, ref in rows:
            a, b = best(ours, args.repeats), best(ref, args.repeats)
            print(f"| {name} | {step} | {a:.3f} | {b:.3f} | {b / a:.2f} |")
    print(f"\n{args.threads} threads, best of {args.repeats} after a warm-up; onnxruntime {ort.__version__}.")


if __name__ == "__main__":
    main()
