#!/usr/bin/python3
"""The word_prior of given words: a checkpoint's word_prior.weight and word_prior.bias applied to
the unit-length built-in embedding of each word (standardised units: 0 is the training words' mean
out-of-fold prior, 1 its standard deviation).

  tools/word-prior.py --model fd.safetensors --words painful,dangerous,delightful,the [--channels AU06,AU07]

Needs numpy (Debian python3-numpy) and an F32 or F16 checkpoint with the word_prior extension.
A diagnostic for the docs; the product does not use it.
"""
import argparse
import importlib.util
import json
import os
import struct

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
CHANNELS = ["AU01", "AU02", "AU04", "AU05", "AU06", "AU07", "RX", "RY", "RZ"]


def tensors(path):
    b = open(path, "rb").read()
    n = struct.unpack("<Q", b[:8])[0]
    head = json.loads(b[8:8 + n])
    out = {}
    for k, v in head.items():
        if k == "__metadata__":
            continue
        dt = {"F32": np.float32, "F16": np.float16}[v["dtype"]]
        s, e = v["data_offsets"]
        out[k] = np.frombuffer(b[8 + n + s:8 + n + e], dtype=dt).reshape(v["shape"]).astype(np.float64)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--words", required=True, help="comma-separated words")
    ap.add_argument("--channels", default="AU04,AU06,AU07,RY")
    ap.add_argument("--table", default=os.path.join(os.path.dirname(HERE), "assets", "wink-glove-100d-50k.ufemb"))
    a = ap.parse_args()
    spec = importlib.util.spec_from_file_location("embedding_probe", os.path.join(HERE, "embedding-probe.py"))
    probe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(probe)
    t = tensors(a.model)
    if "word_prior.weight" not in t:
        raise SystemExit(f"{a.model}: no word_prior tensors (a checkpoint without the word_prior extension)")
    w, b = t["word_prior.weight"], t["word_prior.bias"]
    words, vec = probe.read_table(a.table)
    idx = {x: i for i, x in enumerate(words)}
    show = a.channels.split(",")
    print("| word | " + " | ".join(show) + " |")
    print("|---" * (len(show) + 1) + "|")
    for word in a.words.split(","):
        if word not in idx:
            print(f"| {word} | " + " | ".join("not in the table" for _ in show) + " |")
            continue
        e = vec[idx[word]]
        p = dict(zip(CHANNELS, w @ (e / np.linalg.norm(e)) + b))
        print(f"| {word} | " + " | ".join(f"{p[c]:+.2f}" for c in show) + " |")


if __name__ == "__main__":
    main()
