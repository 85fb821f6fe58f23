#!/usr/bin/python3
"""Whether the training words' own ground-truth responses, read linearly from the word embeddings,
reach the words the training lacks.

Where tools/embedding-probe.py asks whether the embeddings carry the generator's word classes (its
labels are the generator's word lists), this asks what a learner could get from the training data
alone: for every word of the SI training speakers' recordings of a demo corpus, the response of a
channel (the mean of its SYNTHETIC ground-truth curve over the word and the 0.3 s after it, minus
the recording's median, as tools/word-response.py measures it) is averaged per word type; a
weighted ridge regression from the unit-length embedding to that mean response is fitted over the
types (weight: occurrences, at most 20; the penalty chosen by 5-fold cross-validation over types).
The generator's word lists are used only to score it: the area under the ROC curve of its
prediction for the class words that no training recording holds against the table's other frequent
words (letters only, the first 20,000, neither in the training nor a class's).

  tools/response-probe.py --corpus demo-corpus [--channels AU04_r,AU06_r,AU07_r]

Needs numpy (Debian python3-numpy). A diagnostic for the docs; the product does not use it.
"""
import argparse
import csv
import importlib.util
import json
import os
import re

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def load_tool(name, file):
    spec = importlib.util.spec_from_file_location(name, os.path.join(HERE, file))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


probe = load_tool("embedding_probe", "embedding-probe.py")
wr = load_tool("word_response", "word-response.py")


def ridge(X, y, wts, lam):
    mu = float(np.average(y, weights=wts))
    A = X.T @ (X * wts[:, None]) + lam * np.eye(X.shape[1])
    return np.linalg.solve(A, X.T @ (wts * (y - mu))), mu


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--corpus", required=True, help="a demo corpus (its manifest.json and source/)")
    ap.add_argument("--channels", default="AU04_r,AU06_r,AU07_r")
    ap.add_argument("--table", default=os.path.join(ROOT, "assets", "wink-glove-100d-50k.ufemb"))
    a = ap.parse_args()
    manifest = json.load(open(os.path.join(a.corpus, "manifest.json")))
    si = manifest["splits"]["si"]
    held_out = set(si["test_speakers"]) | set(si["val_speakers"])
    source = os.path.join(a.corpus, "source")
    recordings = [r for r in json.load(open(os.path.join(source, "recordings.json")))["recordings"]
                  if r["speaker"] not in held_out]
    words, vec = probe.read_table(a.table)
    unit = vec / np.maximum(np.linalg.norm(vec, axis=1, keepdims=True), 1e-12)
    idx = {w: i for i, w in enumerate(words)}
    src = open(os.path.join(ROOT, "core", "prosody", "src", "prosody_gen.cpp")).read()
    classes = {"negative": probe.lexicon(src, "Negative"), "positive": probe.lexicon(src, "Positive")}
    listed = set(classes["negative"]) | set(classes["positive"])
    letters = [i for i, w in enumerate(words) if re.fullmatch(r"[a-z']*[a-z][a-z']*", w)][:20000]
    channels = a.channels.split(",")
    resp = {c: {} for c in channels}
    for rec in recordings:
        spans = wr.read_words(os.path.join(source, rec["words"]))
        with open(os.path.join(source, rec["openface"]), newline="") as f:
            rows = list(csv.DictReader(f))
        t = np.array([float(r["timestamp"]) for r in rows])
        for c in channels:
            x = np.array([float(r[c]) for r in rows])
            for start, end, w in spans:
                resp[c].setdefault(w, []).append(wr.response(t, x, start, end))
    print(f"{len(recordings)} recordings of the SI training speakers (SYNTHETIC ground truth)\n")
    print("| channel | training word types | ridge penalty | CV r over types | class | class words "
          "in training: mean response | absent: AUC against other words | absent: mean prediction "
          "/ other words' |")
    print("|---|---|---|---|---|---|---|---|")
    rng = np.random.default_rng(1)
    for c in channels:
        types = [w for w, v in resp[c].items() if w in idx and np.isfinite(np.nanmean(v))]
        y = np.array([np.nanmean(resp[c][w]) for w in types])
        wts = np.minimum(np.array([len(resp[c][w]) for w in types], float), 20)
        X = unit[[idx[w] for w in types]]
        fold = rng.integers(0, 5, len(types))
        best = None
        for lam in [0.1, 0.3, 1, 3, 10, 30, 100, 300, 1000]:
            pred = np.zeros(len(types))
            for k in range(5):
                w, mu = ridge(X[fold != k], y[fold != k], wts[fold != k], lam)
                pred[fold == k] = X[fold == k] @ w + mu
            r = float(np.corrcoef(pred, y)[0, 1])
            if best is None or r > best[1]:
                best = (lam, r)
        w, mu = ridge(X, y, wts, best[0])
        seen = set(types)
        other = [i for i in letters if words[i] not in seen and words[i] not in listed]
        so = unit[other] @ w + mu
        for name, lex in classes.items():
            absent = [u for u in lex if u not in seen and u in idx]
            present = [u for u in lex if u in seen]
            su = unit[[idx[u] for u in absent]] @ w + mu
            auc = float(np.mean(su[:, None] > so[None, :]))
            g = float(np.mean([np.nanmean(resp[c][u]) for u in present]))
            print(f"| {c} | {len(types)} | {best[0]:g} | {best[1]:.3f} | {name} | {len(present)}: {g:.3f} "
                  f"| {len(absent)}: {auc:.3f} | {su.mean():.3f} / {so.mean():.3f} |")


if __name__ == "__main__":
    main()
