#!/usr/bin/python3
"""Whether the built-in word embeddings carry the generator's word classes to words a corpus lacks.

The rule-based generator (`upperface-rules-v1`, core/prosody/src/prosody_gen.cpp) answers fixed
lists of negative and positive words. This fits, per class, a ridge logistic regression on the
unit-length vectors of the words of the ARCTIC prompts only (the class's words there against every
other ARCTIC word, classes weighted equally), then scores the class's words absent from ARCTIC
against the table's other frequent words (letters only, the first 20,000, neither ARCTIC's nor a
class's). It prints the area under the ROC curve and the recall at a 1 % false-positive rate, and,
per class, how many of the absent words are among the K nearest table words of a class word
present in ARCTIC (what neighbour substitution, `train --text-swap`, can reach).

  tools/embedding-probe.py [--table assets/wink-glove-100d-50k.ufemb] [--k 20]

Needs numpy (Debian python3-numpy). A diagnostic for the docs; the product does not use it.
"""
import argparse
import os
import re
import struct

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def read_table(path):
    b = open(path, "rb").read()
    if b[:8] != b"UFEMBTAB":
        raise SystemExit(f"embedding-probe: {path}: not an upperface embedding table")
    n, dim = struct.unpack("<II", b[12:20])
    rows = np.frombuffer(b, dtype=np.uint8, count=(n + 1) * (4 + dim), offset=64).reshape(n + 1, 4 + dim)
    scale = rows[:, :4].copy().view("<f4")[:, 0]
    vec = rows[:, 4:].copy().view(np.int8).astype(np.float64) * scale[:, None]
    p = 64 + (n + 1) * (4 + dim)
    words = []
    for _ in range(n):
        k = b[p]
        words.append(b[p + 1 : p + 1 + k].decode())
        p += 1 + k
    return words, vec[:n]


def lexicon(src, name):
    m = re.search(r"k" + name + r"\[\] = \{(.*?)\};", src, re.S)
    if not m:
        raise SystemExit(f"embedding-probe: no k{name} list in the generator's source")
    return re.findall(r'"([^"]*)"', m.group(1))


def logistic(X, y, lam, steps=3000, lr=2.0):
    w, b0 = np.zeros(X.shape[1]), 0.0
    sw = np.where(y == 1, 0.5 / y.sum(), 0.5 / (1 - y).sum())
    for _ in range(steps):
        p = 1 / (1 + np.exp(-np.clip(X @ w + b0, -30, 30)))
        g = (p - y) * sw
        w -= lr * (X.T @ g + lam * w)
        b0 -= lr * g.sum()
    return w, b0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", default=os.path.join(ROOT, "assets", "wink-glove-100d-50k.ufemb"))
    ap.add_argument("--k", type=int, default=20)
    ap.add_argument("--lambda", dest="lam", type=float, default=0.01)
    a = ap.parse_args()
    words, vec = read_table(a.table)
    unit = vec / np.maximum(np.linalg.norm(vec, axis=1, keepdims=True), 1e-12)
    idx = {w: i for i, w in enumerate(words)}
    src = open(os.path.join(ROOT, "core", "prosody", "src", "prosody_gen.cpp")).read()
    classes = {"negative": lexicon(src, "Negative"), "positive": lexicon(src, "Positive")}
    arctic = set(re.findall(r"[a-z']+", open(os.path.join(ROOT, "assets", "cmuarctic.data")).read().lower()))
    listed = set(classes["negative"]) | set(classes["positive"])
    letters = [i for i, w in enumerate(words) if re.fullmatch(r"[a-z']*[a-z][a-z']*", w)][:20000]
    print("| class | in ARCTIC | absent | AUC, absent vs other words | recall at 1 % FPR |"
          f" absent words among the {a.k} nearest of a present one |")
    print("|---|---|---|---|---|---|")
    for name, lex in classes.items():
        seen = [w for w in lex if w in arctic and w in idx]
        unseen = [w for w in lex if w not in arctic and w in idx]
        other = sorted(w for w in arctic if w in idx and w not in listed)
        X = unit[[idx[w] for w in seen + other]]
        y = np.array([1.0] * len(seen) + [0.0] * len(other))
        w, b0 = logistic(X, y, a.lam)
        test_other = [i for i in letters if words[i] not in arctic and words[i] not in listed]
        st = unit[[idx[u] for u in unseen]] @ w + b0
        so = unit[test_other] @ w + b0
        auc = float(np.mean(st[:, None] > so[None, :]))
        recall = float(np.mean(st > np.quantile(so, 0.99)))
        reach = set()
        for s in seen:
            sims = unit[letters] @ unit[idx[s]]
            order = [letters[j] for j in np.argsort(-sims) if letters[j] != idx[s]][: a.k]
            reach |= {words[j] for j in order}
        hit = sum(u in reach for u in unseen)
        print(f"| {name} | {len(seen)} | {len(unseen)} | {auc:.3f} | {recall:.2f} | {hit} of {len(unseen)} |")


if __name__ == "__main__":
    main()
