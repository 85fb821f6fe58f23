#!/usr/bin/env python3
"""Writes the small seed corpora of tests/fuzz/corpus/<harness>/ (standard library only).

Usage: tests/fuzz/make_seeds.py [REPO [UPPERFACE_CLI]]
With the CLI, tiny transformer checkpoints (init-model) join the hand-written LSTM one.
Each seed is a small valid (or nearly valid) input, so that mutations start inside the format.
"""
import base64, json, os, struct, subprocess, sys, tempfile, wave, io, math

repo = sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(__file__), "..", "..")
out = os.path.join(repo, "tests", "fuzz", "corpus")

def put(harness, name, data):
    d = os.path.join(out, harness)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data if isinstance(data, bytes) else data.encode())

# real files in the repository's own formats, where small
def copy(harness, src, name, max_bytes=20000):
    if os.path.exists(src):
        put(harness, name, open(src, "rb").read()[:max_bytes])

# audio: short WAVs (16-bit mono, 8-bit stereo)
for name, ch, width, rate in (("mono16.wav", 1, 2, 16000), ("stereo8.wav", 2, 1, 8000)):
    b = io.BytesIO()
    with wave.open(b, "wb") as w:
        w.setnchannels(ch); w.setsampwidth(width); w.setframerate(rate)
        frames = bytearray()
        for i in range(400):
            v = math.sin(i / 10.0)
            for _ in range(ch):
                frames += struct.pack("<h", int(v * 3000)) if width == 2 else bytes([int(128 + 100 * v)])
        w.writeframes(bytes(frames))
    put("audio", name, b.getvalue())

# textgrid: long and short text forms
put("textgrid", "long.TextGrid", '''File type = "ooTextFile"
Object class = "TextGrid"

xmin = 0
xmax = 1.5
tiers? <exists>
size = 2
item []:
    item [1]:
        class = "IntervalTier"
        name = "words"
        xmin = 0
        xmax = 1.5
        intervals: size = 3
        intervals [1]:
            xmin = 0
            xmax = 0.4
            text = ""
        intervals [2]:
            xmin = 0.4
            xmax = 0.9
            text = "hello"
        intervals [3]:
            xmin = 0.9
            xmax = 1.5
            text = "world"
    item [2]:
        class = "TextTier"
        name = "notes"
        xmin = 0
        xmax = 1.5
        points: size = 1
        points [1]:
            number = 0.7
            mark = "nod"
''')
put("textgrid", "short.TextGrid", '''File type = "ooTextFile"
Object class = "TextGrid"

0
1.5
<exists>
1
"IntervalTier"
"words"
0
1.5
2
0
0.7
"hello"
0.7
1.5
"world"
''')

# ELAN: the committed fixtures
for n in ("two_speakers.eaf", "overlap.eaf", "unknown_slot.eaf"):
    copy("eaf", os.path.join(repo, "tests", "fixtures", "eaf", n), n)

# words CSV
put("words_csv", "words.csv", "start_s,end_s,word\n0.10,0.42,hello\n0.42,0.90,world\n1.20,1.60,again\n")

# OpenFace: the 2.x form with ", " separators
cols = ["frame", "face_id", "timestamp", "confidence", "success", "pose_Rx", "pose_Ry", "pose_Rz",
        "AU01_r", "AU02_r", "AU04_r", "AU05_r", "AU06_r", "AU07_r"]
rows = [", ".join(cols)]
for i in range(6):
    rows.append(", ".join([str(i + 1), "0", "%.3f" % (i / 30), "0.98", "1", "0.01", "-0.02", "0.03",
                           "1.2", "0.5", "0", "0.3", "0", "0.1"]))
put("openface", "openface2.csv", "\n".join(rows) + "\n")

# curves CSV
hdr = "frame,timestamp,AU01_r,AU02_r,AU04_r,AU05_r,AU06_r,AU07_r,pose_Rx,pose_Ry,pose_Rz,fps,synthetic,source"
lines = [hdr] + ["%d,%r,%s,24,1,synthetic:seed" % (k + 1, k / 24, ",".join(["0.5"] * 6 + ["0.01"] * 3))
                 for k in range(5)]
put("curves", "curves.csv", "\n".join(lines) + "\n")

# session
put("session", "session.json", json.dumps({
    "format": "upperface-session", "version": 1, "name": "s", "audio": "a.wav",
    "words": {"path": "a.TextGrid", "tier": "words"},
    "ground_truth": {"path": "a.gt.csv", "synthetic": True},
    "predictions": [{"name": "greedy", "path": "p.csv", "model": "m.safetensors",
                     "decoding": {"mode": "greedy"}, "created": "2026-01-01T00:00:00Z"}],
    "annotations": {"path": "a.annotations.TextGrid"}}, indent=1))

# safetensors: the container with every dtype
def safetensors(tensors, metadata=None):
    header, blob = {}, b""
    if metadata:
        header["__metadata__"] = metadata
    for name, dtype, shape, data in tensors:
        header[name] = {"dtype": dtype, "shape": shape, "data_offsets": [len(blob), len(blob) + len(data)]}
        blob += data
    h = json.dumps(header).encode()
    h += b" " * ((8 - (len(h) + 8) % 8) % 8)
    return struct.pack("<Q", len(h)) + h + blob

f32 = lambda vals: struct.pack("<%df" % len(vals), *vals)
put("safetensors", "dtypes.safetensors", safetensors([
    ("a", "F32", [2, 3], f32([1, 2, 3, 4, 5, 6])),
    ("b", "F16", [2], struct.pack("<2H", 0x3c00, 0xc000)),
    ("c", "BF16", [1, 2], struct.pack("<2H", 0x3f80, 0x4000)),
    ("d", "I64", [3], struct.pack("<3q", 1, -2, 3))], {"note": "seed"}))

# tensor batches for the harness's config (f0_frames_per_word 4, text_dim 3): B=1, W=2, T=3
B, W, L, E, C, T = 1, 2, 4, 3, 9, 3
put("tensor_batch", "batch.safetensors", safetensors([
    ("f0", "F32", [B, W, L], f32([0.1 * i for i in range(B * W * L)])),
    ("f0_mask", "F32", [B, W, L], f32([1.0] * (B * W * L))),
    ("text", "F32", [B, W, E], f32([0.2] * (B * W * E))),
    ("word_pos", "F32", [B, W], f32([0.0, 1.0])),
    ("word_mask", "F32", [B, W], f32([1.0, 1.0])),
    ("tokens_in", "I64", [B, C, T], struct.pack("<%dq" % (B * C * T), *([3] * (B * C * T)))),
    ("targets", "I64", [B, C, T], struct.pack("<%dq" % (B * C * T), *([4] * (B * C * T)))),
    ("frame_mask", "F32", [B, T], f32([1.0] * (B * T)))]))

# .npy: the committed fixtures are seeds already
fx = os.path.join(repo, "tests", "fixtures", "npy")
for n in ("f4_3x4.npy", "f8_3x4.npy", "f4_3x4_v2.npy", "f4_4x4_pause.npy"):
    put("npy", n, open(os.path.join(fx, n), "rb").read())

# embedding table: 3 words of 4 dims (the harness recomputes the checksum)
words = [b"hello", b"world", b"again"]
body = b""
for i in range(len(words) + 1):
    body += struct.pack("<f", 0.01) + bytes([(i * 7 + k) % 256 for k in range(4)])
wb = b"".join(bytes([len(w)]) + w for w in words)
body += wb
head = b"UFEMBTAB" + struct.pack("<IIII", 1, len(words), 4, len(wb)) + struct.pack("<Q", 0)
head += b"seed".ljust(32, b"\0")
put("embedding_table", "tiny.ufemb", head + body)

# glTF head: one triangle with a morph target and a named pivot node, buffers as a data URI
pos = f32([0, 0, 0, 1, 0, 0, 0, 1, 0])
dpos = f32([0, 0, 0.1, 0, 0, 0.1, 0, 0, 0.1])
idx = struct.pack("<3H", 0, 1, 2) + b"\0\0"
buf = pos + dpos + idx
gltf = {
    "asset": {"version": "2.0"},
    "scene": 0, "scenes": [{"nodes": [0]}],
    "nodes": [{"name": "neck", "children": [1]}, {"name": "face", "mesh": 0}],
    "meshes": [{"name": "face", "extras": {"targetNames": ["browInnerUp"]},
                "primitives": [{"attributes": {"POSITION": 0}, "indices": 2, "targets": [{"POSITION": 1}]}]}],
    "accessors": [
        {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]},
        {"bufferView": 0, "byteOffset": 36, "componentType": 5126, "count": 3, "type": "VEC3"},
        {"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"}],
    "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 72},
                    {"buffer": 0, "byteOffset": 72, "byteLength": 6}],
    "buffers": [{"byteLength": len(buf),
                 "uri": "data:application/octet-stream;base64," + base64.b64encode(buf).decode()}]}
put("gltf_head", "triangle.gltf", json.dumps(gltf, indent=1))

# AU mapping
put("au_mapping", "mapping.json", json.dumps({
    "format": "upperface-au-mapping/1", "au_full_scale": 5.0,
    "aus": {"AU01": {"gain": 1.0, "blendshapes": {"browInnerUp": 1.0}},
            "AU04": {"gain": 1.5, "blendshapes": {"browDown_L": 0.8, "browDown_R": 0.8}}},
    "rotation_gain": {"RX": 1.0, "RY": 1.0, "RZ": 1.0}}, indent=1))

# study plan
put("study_plan", "plan.json", json.dumps({
    "format": "upperface-study-plan", "version": 1, "name": "seed", "seed": 7, "participants": 8,
    "conditions": [{"id": "M", "kind": "model", "model": "m.safetensors"}, {"id": "GT", "kind": "ground_truth"}],
    "ipus": [{"id": "ipu0", "session": "a.json", "utterance": "u0", "start_s": 1.0, "end_s": 3.0},
             {"id": "ipu1", "session": "b.json", "utterance": "u1", "start_s": 5.0, "end_s": 7.1}]}, indent=1))

# ratings
put("ratings", "ratings.csv", "participant,condition,kind,expected_answer,naturalness,coherence\n"
    "P1,A,trial,,1,2\nP2,A,trial,,2,NA\n\"P3\",B,trial,,6,5\r\nP1,GT,attention,2,2,2\n")

# corpus manifest (the recordings it names do not exist: the harness reads the manifest only)
put("corpus_manifest", "manifest.json", json.dumps({
    "format": "upperface-corpus", "version": 1,
    "config": {"au_max": 5.0, "bins": 64, "f0_frames_per_word": 4, "f0_hop_s": 0.005, "f0_max_hz": 550.0,
               "f0_min_hz": 50.0, "fps": 24.0, "ipu_pause_s": 0.2, "max_frames": 124, "max_words": 64,
               "rot_range_rad": 0.5, "text_dim": 3, "text_embedding": "seed"},
    "recordings": [{"id": "r1", "speaker": "s1", "file": "recordings/r1.safetensors", "ipus": 2,
                    "frames": 48, "synthetic": True}],
    "splits": {"sd": {"train": [["r1", 0]], "val": [["r1", 1]], "test": []},
               "si": {"train": [["r1", 0]], "val": [], "test": [["r1", 1]], "val_speakers": [],
                      "test_speakers": ["s1"]}},
    "speakers": {"s1": {"f0_ref_hz": 120.0, "voiced_frames": 40, "recordings": 1}}}, indent=1))



demo = "/work/demo-corpus/source/s01-us-m3"  # SYNTHETIC demo corpus, when present
copy("textgrid", os.path.join(demo, "arctic_a0001.TextGrid"), "arctic_a0001.TextGrid")

# checkpoints: a tiny LSTM (written here) and, with the CLI, tiny transformers (init-model)
lstm_cfg = {"ablate": [], "arch": "lstm", "au_max": 5.0, "bins": 4,
            "channels": ["AU01", "AU02", "AU04", "AU05", "AU06", "AU07", "RX", "RY", "RZ"],
            "dec_units": [2], "dropout": 0.1, "enc_units": [2], "f0_frames_per_word": 2, "f0_hop_s": 0.005,
            "f0_max_hz": 550.0, "f0_min_hz": 50.0, "format": "upperface-lstm", "fps": 24.0, "leaky_alpha": 0.01,
            "max_frames": 124, "max_words": 64, "rot_range_rad": 0.5, "text_dim": 2, "text_embedding": "seed",
            "version": 1}
tensors = []
def bilstm(prefix, D, H):
    for suf in ("_l0", "_l0_reverse"):
        for name, shape in (("weight_ih", [4 * H, D]), ("weight_hh", [4 * H, H]), ("bias_ih", [4 * H]),
                            ("bias_hh", [4 * H])):
            n = 1
            for d in shape:
                n *= d
            tensors.append((prefix + "." + name + suf, "F32", shape, f32([0.01 * (i % 7) for i in range(n)])))
bilstm("encoder.lstm.0", 2 * 2 + 2, 2)
for c in range(9):
    bilstm("decoders.%d.lstm.0" % c, 4, 2)
    tensors.append(("decoders.%d.head.weight" % c, "F32", [4, 4], f32([0.1] * 16)))
    tensors.append(("decoders.%d.head.bias" % c, "F32", [4], f32([0.0] * 4)))
put("model", "lstm.safetensors", safetensors(tensors, {"config": json.dumps(lstm_cfg, separators=(",", ":"))}))
if len(sys.argv) > 2:
    cli = sys.argv[2]
    tiny = {"d_model": 8, "n_heads": 2, "d_ff": 8, "enc_layers": 1, "cmam_layers": 1, "dec_layers": 1,
            "bins": 4, "f0_frames_per_word": 2, "text_dim": 2}
    with tempfile.TemporaryDirectory() as tmp:
        cfg = os.path.join(tmp, "cfg.json")
        json.dump(tiny, open(cfg, "w"))
        for name, extra in (("transformer.safetensors", []), ("frame_decoder.safetensors", ["--extension", "frame_decoder"])):
            if extra:
                json.dump(dict(tiny, frame_channels=4, frame_layers=1), open(cfg, "w"))
            dst = os.path.join(tmp, name)
            subprocess.run([cli, "init-model", "-o", dst, "--config", cfg, "--text-embedding", "seed", "--dtype", "BF16"] + extra,
                           check=True, stdout=subprocess.DEVNULL)
            put("model", name, open(dst, "rb").read())

# Regression inputs (tests/fuzz/regressions/<harness>/): one per failure class found by fuzzing,
# each of which crashed a parser, allocated from an unchecked count or escaped as a foreign
# exception before the parsers checked it. The replay CTests run them in the ordinary build.
reg = os.path.join(repo, "tests", "fuzz", "regressions")
def put_reg(harness, name, data):
    d = os.path.join(reg, harness)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data if isinstance(data, bytes) else data.encode())

deep = lambda n, inner="1": "[" * n + inner + "]" * n
def gltf_count(count, extras="{}"):
    return ('{"asset":{"version":"2.0"},"scene":0,"scenes":[{"nodes":[0]}],"nodes":[{"name":"n","mesh":0}],'
            '"meshes":[{"name":"m","extras":%s,"primitives":[{"attributes":{"POSITION":0}}]}],'
            '"accessors":[{"bufferView":0,"componentType":5126,"count":%s,"type":"VEC3"}],'
            '"bufferViews":[{"buffer":0,"byteLength":8}],'
            '"buffers":[{"byteLength":8,"uri":"data:application/octet-stream;base64,AAAAAAAAAAA="}]}' % (extras, count))
put_reg("gltf_head", "count-wraps.gltf", gltf_count("4611686018427387904"))
put_reg("gltf_head", "count-1e12.gltf", gltf_count("1000000000000"))
put_reg("gltf_head", "count-1e8.gltf", gltf_count("100000000"))
put_reg("gltf_head", "deep-extras.gltf", gltf_count("1", deep(60000)))
def st_header(h, data=b""):
    h = h.encode()
    h += b" " * ((8 - (len(h) + 8) % 8) % 8)
    return struct.pack("<Q", len(h)) + h + data
deep_shape = st_header('{"a":{"dtype":"F32","shape":' + deep(60000) + ',"data_offsets":[0,0]}}')
put_reg("safetensors", "deep-shape.safetensors", deep_shape)
put_reg("safetensors", "number-1e400.safetensors",
        st_header('{"a":{"dtype":"F32","shape":[1e400],"data_offsets":[0,4]}}', b"\0" * 4))
put_reg("model", "deep-shape.safetensors", deep_shape)
big_cfg = {"au_max": 5.0, "bins": 64, "channels": ["AU01", "AU02", "AU04", "AU05", "AU06", "AU07", "RX", "RY", "RZ"],
           "cmam_layers": 8, "d_ff": 4096, "d_model": 1024, "dec_layers": 8, "dropout": 0.1, "enc_layers": 8,
           "f0_frames_per_word": 100, "f0_hop_s": 0.005, "f0_max_hz": 550.0, "f0_min_hz": 50.0,
           "format": "upperface-transformer", "fps": 24.0, "max_frames": 124, "max_words": 64, "n_heads": 8,
           "rot_range_rad": 0.5, "text_dim": 100, "version": 1}
put_reg("model", "config-without-tensors.safetensors",
        st_header(json.dumps({"__metadata__": {"config": json.dumps(big_cfg)}})))
put_reg("model", "config-deep.safetensors",
        st_header(json.dumps({"__metadata__": {"config": '{"format":' + deep(60000) + "}"}})))
put_reg("tensor_batch", "deep-shape.safetensors", deep_shape)
def npy_raw(shape):
    header = "{'descr': '<f4', 'fortran_order': False, 'shape': %s, }" % shape
    header += " " * ((64 - (10 + len(header) + 1) % 64) % 64) + "\n"
    if len(header) < 65536:
        pre = b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header))
    else:
        pre = b"\x93NUMPY\x02\x00" + struct.pack("<I", len(header))
    return pre + header.encode() + b"\0" * 16
put_reg("npy", "dimension-20-digits.npy", npy_raw("(99999999999999999999, 4)"))
put_reg("npy", "spaces-40k.npy", npy_raw("(2," + " " * 40000 + "4)"))
put_reg("npy", "product-wraps.npy", npy_raw("(4, 4611686018427387904)"))
put_reg("npy", "empty.npy", npy_raw("(0, 4)"))
put_reg("session", "number-1e400.session.json",
        '{"format":"upperface-session","version":1e400,"audio":"a.wav","words":{"path":"w.csv"}}')
put_reg("session", "name-1e400.session.json",
        '{"format":"upperface-session","version":1,"name":1e400,"audio":"a.wav","words":{"path":"w.csv"}}')
put_reg("session", "deep.session.json",
        '{"format":"upperface-session","version":1,"audio":"a.wav","words":{"path":"w.csv","x":' + deep(60000) + "}}")
put_reg("study_plan", "seed-1e400.plan.json",
        '{"format":"upperface-study-plan","version":1,"seed":1e400,"conditions":[],"ipus":[]}')
put_reg("study_plan", "deep.plan.json", '{"format":"upperface-study-plan","version":1,"name":' + deep(60000) + "}")
put_reg("au_mapping", "deep.mapping.json", '{"aus":' + deep(60000) + "}")
put_reg("corpus_manifest", "deep.manifest.json", '{"format":"upperface-corpus","config":' + deep(60000) + "}")
of_hdr = ("frame, timestamp, confidence, success, AU01_r, AU02_r, AU04_r, AU05_r, AU06_r, AU07_r, "
          "pose_Rx, pose_Ry, pose_Rz\n")
of_row = ", 0.98, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0\n"
put_reg("openface", "last-timestamp-400000.csv", of_hdr + "1, 0" + of_row + "2, 400000" + of_row)
put_reg("openface", "timestamp-1e300.csv", of_hdr + "1, 0" + of_row + "2, 1e300" + of_row)
