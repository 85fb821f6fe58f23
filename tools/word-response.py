#!/usr/bin/python3
"""How strongly a model answers given words, beside the SYNTHETIC ground truth.

For every occurrence of each listed word in a corpus source (the recordings.json that
`upperface corpus demo` writes beside its audio), the response of a channel is the mean of its
curve over the word and the 0.3 s after it, minus the recording's median (its rest level). The
ground truth is the recording's curves CSV; the prediction is `upperface predict` on the same
audio and words, made here once per recording (cached in --pred).

  tools/word-response.py --source check-corpus/source --model assets/model.safetensors \
      --channel AU07_r --words struggled,terrible,problem,painful,dangerous,lose

Needs numpy (Debian python3-numpy). A diagnostic for the docs; the product does not use it.
"""
import argparse
import csv
import json
import os
import re
import subprocess
import sys

import numpy as np


def read_curves(path, channel):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows or channel not in rows[0]:
        sys.exit(f"word-response: {path}: no column {channel}")
    t = np.array([float(r["timestamp"]) for r in rows])
    x = np.array([float(r[channel]) for r in rows])
    return t, x


def read_words(path):
    text = open(path, encoding="utf-8").read()
    found = re.findall(r'xmin = ([\d.]+)\s+xmax = ([\d.]+)\s+text = "([^"]*)"', text)
    return [(float(a), float(b), w.lower().strip(".,;:?!\"'")) for a, b, w in found if w.strip()]


def response(t, x, start, end):
    window = (t >= start) & (t <= end + 0.3)
    if not window.any():
        return float("nan")
    return float(x[window].mean() - np.median(x))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--source", required=True, help="a corpus source directory with recordings.json")
    ap.add_argument("--model", required=True, help="the checkpoint to run with upperface predict")
    ap.add_argument("--channel", required=True, help="a curves column, e.g. AU07_r")
    ap.add_argument("--words", required=True, help="comma-separated words")
    ap.add_argument("--pred", default="word-response", help="where the predictions are cached")
    ap.add_argument("--upperface", default=os.path.join(os.path.dirname(__file__), "../build/app/upperface"))
    a = ap.parse_args()
    wanted = [w.strip().lower() for w in a.words.split(",") if w.strip()]
    manifest = json.load(open(os.path.join(a.source, "recordings.json")))
    os.makedirs(a.pred, exist_ok=True)
    per_word = {w: [] for w in wanted}
    for rec in manifest["recordings"]:
        words_path = os.path.join(a.source, rec["words"])
        words = [w for w in read_words(words_path) if w[2] in per_word]
        if not words:
            continue
        pred = os.path.join(a.pred, rec["id"] + ".csv")
        if not os.path.exists(pred):
            run = subprocess.run([a.upperface, "predict", "--audio", os.path.join(a.source, rec["audio"]),
                                  "--words", words_path, "--model", a.model, "--threads", "1", "-o", pred],
                                 capture_output=True, text=True)
            if run.returncode != 0:
                sys.exit(f"word-response: upperface predict failed on {rec['id']}:\n{run.stderr}")
        tg, xg = read_curves(os.path.join(a.source, rec["openface"]), a.channel)
        tp, xp = read_curves(pred, a.channel)
        for start, end, w in words:
            per_word[w].append((response(tg, xg, start, end), response(tp, xp, start, end)))
    print(f"{a.channel}: mean response over each word and 0.3 s after it, minus the recording's median "
          f"(SYNTHETIC ground truth)")
    print(f"| word | occurrences | ground truth | {os.path.basename(a.model)} | share |")
    print("|---|---|---|---|---|")
    for w in wanted:
        r = np.array(per_word[w])
        if len(r) == 0:
            print(f"| {w} | 0 | | | |")
            continue
        g, p = r[:, 0].mean(), r[:, 1].mean()
        print(f"| {w} | {len(r)} | {g:.3f} | {p:.3f} | {p / g if g else float('nan'):.2f} |")


if __name__ == "__main__":
    main()
