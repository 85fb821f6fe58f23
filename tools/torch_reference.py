#!/usr/bin/python3
# Independent PyTorch implementation of the upper-face transformer of ../shared/spec/MODEL.md:
# checks it against a parity fixture, writes ablation fixtures, and times training (the bench) of
# the transformer and of the LSTM baseline (nn.LSTM, the shapes of upperface/model/lstm.hpp).
#
# Optional: needs only python3-torch (Debian's, 1.13) and, for honest speed, libopenblas0-pthread.
# Nothing in the project needs Python to build, run or test; this script makes fixtures and
# measures the PyTorch baseline of `upperface bench`.
#
#   tools/torch_reference.py check ../shared/fixtures/parity/small
#   tools/torch_reference.py make-fixture --ablate cmam --out tests/fixtures/parity_ablate_cmam
#   tools/torch_reference.py bench --threads 2 --batch 32 --words 16 --frames 124 --json
#   tools/torch_reference.py bench --arch lstm --threads 2 --json
import argparse
import json
import math
import os
import struct
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

CHANNELS = ["AU01", "AU02", "AU04", "AU05", "AU06", "AU07", "RX", "RY", "RZ"]
ABLATIONS = ("speech", "text", "cmam", "aur")
AUR_FILTERS = 64  # fixed by MODEL.md (not a config key)
F0_FILTERS = 64

# ---------------------------------------------------------------------------------------------
# [SECTION] safetensors (pure Python: 8-byte little-endian header size, JSON header, raw data)

_DTYPES = {"F32": torch.float32, "I64": torch.int64, "F64": torch.float64, "I32": torch.int32}
_NAMES = {v: k for k, v in _DTYPES.items()}


def read_safetensors(path):
    """Returns (tensors by name, metadata dict). Raises ValueError naming the file on bad input."""
    with open(path, "rb") as f:
        blob = f.read()
    if len(blob) < 8:
        raise ValueError(f"{path}: truncated (no header size)")
    n = struct.unpack("<Q", blob[:8])[0]
    if n > len(blob) - 8:
        raise ValueError(f"{path}: header size {n} exceeds the file")
    try:
        header = json.loads(blob[8 : 8 + n].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: the header is not JSON ({e})")
    if not isinstance(header, dict):
        raise ValueError(f"{path}: the header is not a JSON object")
    meta = header.pop("__metadata__", {}) or {}
    data = blob[8 + n :]
    out = {}
    for name, info in header.items():
        try:
            s, e = info["data_offsets"]
            dt = _DTYPES[info["dtype"]]
            if not 0 <= s <= e <= len(data):
                raise ValueError("offsets outside the data")
            t = torch.frombuffer(bytearray(data[s:e]), dtype=dt) if e > s else torch.empty(0, dtype=dt)
            out[name] = t.reshape(info["shape"]).clone()
        except (KeyError, TypeError, ValueError, RuntimeError) as err:
            raise ValueError(f"{path}: tensor {name}: malformed entry ({err})")
    return out, meta


def write_safetensors(path, tensors, metadata=None):
    """Writes tensors (sorted by name) with string metadata; temporary file then rename."""
    header, chunks, off = {}, [], 0
    if metadata:
        header["__metadata__"] = {k: str(v) for k, v in metadata.items()}
    for name in sorted(tensors):
        t = tensors[name].detach().contiguous().cpu()
        # Debian's torch comes without numpy: bytes through a uint8 view.
        raw = bytes(t.flatten().view(torch.uint8).tolist()) if t.numel() else b""
        header[name] = {"dtype": _NAMES[t.dtype], "shape": list(t.shape), "data_offsets": [off, off + len(raw)]}
        chunks.append(raw)
        off += len(raw)
    h = json.dumps(header, separators=(",", ":")).encode("utf-8")
    h += b" " * ((8 - len(h) % 8) % 8)  # keeps the data 8-byte aligned
    tmp = str(path) + ".tmp"
    with open(tmp, "wb") as f:
        f.write(struct.pack("<Q", len(h)))
        f.write(h)
        for c in chunks:
            f.write(c)
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------------------
# [SECTION] the model (names = MODEL.md's state_dict names)


def positional_encoding(pos, d):
    """pos [...] float positions -> [..., d]; PE[2i] = sin(p / 10000^(2i/d)), PE[2i+1] = cos(.)."""
    i = torch.arange(0, d, 2, dtype=torch.float64)
    div = torch.pow(10000.0, i / d)  # [d/2]
    ang = pos.to(torch.float64).unsqueeze(-1) / div  # [..., d/2]
    pe = torch.stack([torch.sin(ang), torch.cos(ang)], dim=-1).flatten(-2)  # interleaved [..., d]
    return pe.to(torch.float32)


class F0Encoder(nn.Module):
    """Per word: three masked Conv1d(k=3, pad 1) + ReLU, masked mean over real frames, Linear(64->d)."""

    def __init__(self, d):
        super().__init__()
        self.conv = nn.ModuleList(
            [nn.Conv1d(1, F0_FILTERS, 3, padding=1), nn.Conv1d(F0_FILTERS, F0_FILTERS, 3, padding=1),
             nn.Conv1d(F0_FILTERS, F0_FILTERS, 3, padding=1)])
        self.proj = nn.Linear(F0_FILTERS, d)

    def forward(self, f0, f0_mask):
        B, W, L = f0.shape
        x = f0.reshape(B * W, 1, L)  # [BW,1,L]
        m = f0_mask.reshape(B * W, 1, L)
        for conv in self.conv:
            x = F.relu(conv(x * m))  # [BW,64,L]
        # Padding words have no real frame: clamp keeps them finite (they are masked downstream).
        x = (x * m).sum(-1) / m.sum(-1).clamp(min=1.0)  # [BW,64]
        return self.proj(x).reshape(B, W, -1)  # [B,W,d]


class Stack(nn.Module):
    """Holds `layers` so the state_dict names read `<name>.layers.{i}.*`."""

    def __init__(self, layers):
        super().__init__()
        self.layers = nn.ModuleList(layers)


class ChannelDecoder(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        d = cfg["d_model"]
        self.embed = nn.Embedding(cfg["bins"] + 1, d)
        self.layers = nn.ModuleList([_dec_layer(cfg) for _ in range(cfg["dec_layers"])])


class AuR(nn.Module):
    """Causal convs over the concatenated channel outputs, then one head per channel; with the
    `aur` ablation no convs and each head reads its own channel decoder's output ([V, d])."""

    def __init__(self, cfg, ablate_aur):
        super().__init__()
        d, C, V = cfg["d_model"], len(cfg["channels"]), cfg["bins"]
        self.ablated = ablate_aur
        if not ablate_aur:
            self.conv = nn.ModuleList([nn.Conv1d(C * d, AUR_FILTERS, 3), nn.Conv1d(AUR_FILTERS, AUR_FILTERS, 3),
                                       nn.Conv1d(AUR_FILTERS, AUR_FILTERS, 3)])
        self.heads = nn.ModuleList([nn.Linear(d if ablate_aur else AUR_FILTERS, V) for _ in range(C)])

    def forward(self, H):  # H: list of C tensors [B,T,d] -> logits [B,C,T,V]
        if self.ablated:
            return torch.stack([head(h) for head, h in zip(self.heads, H)], dim=1)
        x = torch.cat(H, dim=-1).transpose(1, 2)  # [B,Cd,T]
        for conv in self.conv:
            x = F.relu(conv(F.pad(x, (2, 0))))  # left padding 2: causal, [B,64,T]
        x = x.transpose(1, 2)  # [B,T,64]
        return torch.stack([head(x) for head in self.heads], dim=1)


def _enc_layer(cfg):
    return nn.TransformerEncoderLayer(cfg["d_model"], cfg["n_heads"], cfg["d_ff"], cfg["dropout"], activation="relu",
                                      batch_first=True, norm_first=False)


def _dec_layer(cfg):
    return nn.TransformerDecoderLayer(cfg["d_model"], cfg["n_heads"], cfg["d_ff"], cfg["dropout"], activation="relu",
                                      batch_first=True, norm_first=False)


class UpperFace(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        self.cfg = cfg
        self.ablate = set(cfg.get("ablate", []))
        unknown = self.ablate - set(ABLATIONS)
        if unknown:
            raise ValueError(f"unknown ablation(s) {sorted(unknown)}; known: {ABLATIONS}")
        d = cfg["d_model"]
        self.f0_encoder = F0Encoder(d)
        self.text_proj = nn.Linear(cfg["text_dim"], d)
        self.encoder = Stack([_enc_layer(cfg) for _ in range(cfg["enc_layers"])])
        if "cmam" not in self.ablate:
            self.cmam = Stack([_dec_layer(cfg) for _ in range(cfg["cmam_layers"])])
        self.decoders = nn.ModuleList([ChannelDecoder(cfg) for _ in cfg["channels"]])
        self.aur = AuR(cfg, "aur" in self.ablate)
        # Training only: after every PE sum (z, t, each decoder input), as the C++ trainer does;
        # inside the layers PyTorch's own. No parameters, so no state_dict entry.
        self.drop = nn.Dropout(cfg["dropout"])

    def memory(self, f0, f0_mask, text, word_pos, word_mask):
        """-> M [B,W,d] (valid on real words)."""
        if "speech" in self.ablate:
            f0 = torch.zeros_like(f0)
        if "text" in self.ablate:
            text = torch.zeros_like(text)
        pad = word_mask < 0.5  # [B,W] True on padding
        pe = positional_encoding(word_pos, self.cfg["d_model"])  # [B,W,d]
        z = self.drop(self.f0_encoder(f0, f0_mask) + pe)
        for layer in self.encoder.layers:
            z = layer(z, src_key_padding_mask=pad)
        t = self.drop(self.text_proj(text) + pe)
        if "cmam" in self.ablate:
            return z + t  # speech encoding plus projected text, no cross-attention
        for layer in self.cmam.layers:
            t = layer(t, z, tgt_key_padding_mask=pad, memory_key_padding_mask=pad)
        return t

    def decode(self, M, word_mask, tokens_in):
        """tokens_in [B,C,T] -> logits [B,C,T,V] (causal: position t sees tokens_in[..., :t+1])."""
        B, C, T = tokens_in.shape
        d = self.cfg["d_model"]
        pad = word_mask < 0.5
        causal = torch.triu(torch.full((T, T), float("-inf")), diagonal=1)
        pe = positional_encoding(torch.arange(T, dtype=torch.float32), d)  # [T,d]
        H = []
        for c, dec in enumerate(self.decoders):
            x = self.drop(dec.embed(tokens_in[:, c]) * math.sqrt(d) + pe)  # [B,T,d]
            for layer in dec.layers:
                x = layer(x, M, tgt_mask=causal, memory_key_padding_mask=pad)
            H.append(x)
        return self.aur(H)

    def forward(self, inp):
        M = self.memory(inp["f0"], inp["f0_mask"], inp["text"], inp["word_pos"], inp["word_mask"])
        return M, self.decode(M, inp["word_mask"], inp["tokens_in"])

    @torch.no_grad()
    def greedy(self, inp, T):
        """Free-running argmax decoding from BOS for T steps -> [B,C,T] (I64)."""
        M = self.memory(inp["f0"], inp["f0_mask"], inp["text"], inp["word_pos"], inp["word_mask"])
        B, C, V = M.shape[0], len(self.cfg["channels"]), self.cfg["bins"]
        tokens = torch.full((B, C, 1), V, dtype=torch.int64)  # BOS
        out = []
        for t in range(T):
            logits = self.decode(M, inp["word_mask"], tokens)  # [B,C,t+1,V]
            nxt = logits[:, :, -1].argmax(-1)  # [B,C]
            out.append(nxt)
            tokens = torch.cat([tokens, nxt.unsqueeze(-1)], dim=-1)
        return torch.stack(out, dim=-1)


def loss_fn(logits, targets, frame_mask):
    """Mean cross-entropy over channels and real frames. logits [B,C,T,V], targets [B,C,T]."""
    B, C, T, V = logits.shape
    ce = F.cross_entropy(logits.reshape(-1, V), targets.reshape(-1), reduction="none").reshape(B, C, T)
    m = frame_mask.unsqueeze(1).expand(B, C, T)
    return (ce * m).sum() / m.sum()


# ---------------------------------------------------------------------------------------------
# [SECTION] config, random weights and inputs


def small_config(ablate=()):
    """The config of ../shared/fixtures/parity/small (deliberately not the default)."""
    cfg = {"format": "upperface-transformer", "version": 1, "d_model": 32, "n_heads": 4, "d_ff": 48,
           "enc_layers": 2, "cmam_layers": 1, "dec_layers": 2, "channels": CHANNELS, "bins": 16,
           "f0_frames_per_word": 20, "max_words": 12, "max_frames": 30, "text_dim": 24, "fps": 24.0,
           "f0_hop_s": 0.005, "f0_min_hz": 50.0, "f0_max_hz": 550.0, "au_max": 5.0, "rot_range_rad": 0.5,
           "dropout": 0.1}
    if ablate:
        cfg["ablate"] = list(ablate)
    return cfg


def default_config(text_dim=100):
    """MODEL.md's default sizes (d 64, 4 heads, d_ff 400, 4/4/4 layers, 64 bins)."""
    cfg = small_config()
    cfg.update({"d_model": 64, "n_heads": 4, "d_ff": 400, "enc_layers": 4, "cmam_layers": 4, "dec_layers": 4,
                "bins": 64, "f0_frames_per_word": 100, "max_words": 64, "max_frames": 124, "text_dim": text_dim})
    return cfg


def randomise(model, gen):
    """PyTorch's default init, then biases and LayerNorm parameters moved off 0 / 1 (their
    defaults would hide errors in their gradients or in which side a bias is added)."""
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith("bias"):
                p.copy_(0.1 * torch.randn(p.shape, generator=gen))
            elif ".norm" in name and name.endswith("weight"):
                p.copy_(1.0 + 0.1 * torch.randn(p.shape, generator=gen))


def random_inputs(cfg, words, frames, gen):
    """A batch of len(words) IPUs of different lengths, padding last; shapes as the fixtures."""
    B, W, T = len(words), max(words), max(frames)
    L, E, V, C = cfg["f0_frames_per_word"], cfg["text_dim"], cfg["bins"], len(cfg["channels"])
    f0 = torch.zeros(B, W, L)
    f0_mask = torch.zeros(B, W, L)
    text = torch.zeros(B, W, E)
    word_pos = torch.zeros(B, W)
    word_mask = torch.zeros(B, W)
    targets = torch.zeros(B, C, T, dtype=torch.int64)
    frame_mask = torch.zeros(B, T)
    for b in range(B):
        nw, nt = words[b], frames[b]
        word_mask[b, :nw] = 1
        # Word starts: increasing, the first at 0, all inside the IPU's frames.
        gaps = torch.rand(nw, generator=gen) + 0.2
        starts = torch.cumsum(gaps, 0) - gaps[0]
        word_pos[b, :nw] = starts / (starts[-1] + gaps[-1]) * (nt - 1)
        for w in range(nw):
            n = 1 + int(torch.randint(0, L, (1,), generator=gen))
            f0_mask[b, w, :n] = 1
            f0[b, w, :n] = 0.1 + 0.5 * torch.rand(n, generator=gen)
        text[b, :nw] = torch.randn(nw, E, generator=gen)
        targets[b, :, :nt] = torch.randint(0, V, (C, nt), generator=gen)
        frame_mask[b, :nt] = 1
    tokens_in = torch.zeros_like(targets)
    tokens_in[:, :, 0] = V  # BOS
    tokens_in[:, :, 1:] = targets[:, :, :-1]
    tokens_in *= (frame_mask.unsqueeze(1) > 0).long()  # 0 on padding, as the shared fixture
    tokens_in[:, :, 0] = V
    return {"f0": f0, "f0_mask": f0_mask, "text": text, "word_pos": word_pos, "word_mask": word_mask,
            "tokens_in": tokens_in, "targets": targets, "frame_mask": frame_mask}


def load_model(path):
    tensors, meta = read_safetensors(path)
    if "config" not in meta:
        raise ValueError(f"{path}: no __metadata__.config")
    cfg = json.loads(meta["config"])
    if cfg.get("format") != "upperface-transformer" or cfg.get("version") != 1:
        raise ValueError(f"{path}: not an upperface-transformer version 1 checkpoint")
    model = UpperFace(cfg)
    sd = model.state_dict()
    missing = sorted(set(sd) - set(tensors))
    extra = sorted(set(tensors) - set(sd))
    if missing or extra:
        raise ValueError(f"{path}: missing tensors {missing[:5]}, unexpected tensors {extra[:5]}")
    for k, v in tensors.items():
        if list(v.shape) != list(sd[k].shape):
            raise ValueError(f"{path}: {k}: got {list(v.shape)}, expected {list(sd[k].shape)}")
    model.load_state_dict(tensors)
    return model


def compute_expected(model, inp):
    """memory, logits, loss, greedy and grad.* in eval mode (what the fixtures hold)."""
    model.eval()
    model.zero_grad()
    M, logits = model(inp)
    loss = loss_fn(logits, inp["targets"], inp["frame_mask"])
    loss.backward()
    out = {"memory": M.detach(), "logits": logits.detach(), "loss": loss.detach().reshape(1),
           "greedy": model.greedy(inp, inp["tokens_in"].shape[-1])}
    for name, p in model.named_parameters():
        out["grad." + name] = p.grad.detach().clone()
    return out


# ---------------------------------------------------------------------------------------------
# [SECTION] the LSTM baseline (upperface/model/lstm.hpp; names as its checkpoint's)


class BiLstmStack(nn.Module):
    """Per layer: nn.LSTM(bidirectional) of one layer -> LeakyReLU -> dropout, as the C++ baseline."""

    def __init__(self, d_in, units, alpha, dropout):
        super().__init__()
        self.lstm = nn.ModuleList()
        for u in units:
            self.lstm.append(nn.LSTM(d_in, u, num_layers=1, batch_first=True, bidirectional=True))
            d_in = 2 * u
        self.alpha, self.p = alpha, dropout

    def forward(self, x):
        for layer in self.lstm:
            x = F.dropout(F.leaky_relu(layer(x)[0], self.alpha), self.p, self.training)
        return x


class LstmBaseline(nn.Module):
    """Encoder BiLSTMs over words [B,W,2L+E], frames take their word's encoding, one decoder of
    BiLSTMs per channel over frames and a Linear head: logits [B,C,T,V]."""

    def __init__(self, cfg):
        super().__init__()
        L, E = cfg["f0_frames_per_word"], cfg["text_dim"]
        a, p = cfg["leaky_alpha"], cfg["dropout"]
        self.encoder = BiLstmStack(2 * L + E, cfg["enc_units"], a, p)
        K = 2 * cfg["enc_units"][-1]
        self.decoders = nn.ModuleList()
        for _ in cfg["channels"]:
            dec = BiLstmStack(K, cfg["dec_units"], a, p)
            dec.head = nn.Linear(2 * cfg["dec_units"][-1], cfg["bins"])
            self.decoders.append(dec)

    def forward(self, x, word_of):
        """x [B,W,2L+E], word_of [B,T] (I64, every frame in a word) -> logits [B,C,T,V]."""
        enc = self.encoder(x)  # [B,W,K]
        frames = torch.gather(enc, 1, word_of.unsqueeze(-1).expand(-1, -1, enc.shape[-1]))  # [B,T,K]
        return torch.stack([dec.head(dec(frames)) for dec in self.decoders], dim=1)


def lstm_default_config():
    """LstmConfig's defaults: 200/100 units, 64 bins, 100 F0 frames per word, 768-dim text."""
    return {"enc_units": [200, 100], "dec_units": [200, 100], "leaky_alpha": 0.01, "dropout": 0.1,
            "bins": 64, "f0_frames_per_word": 100, "text_dim": 768, "channels": CHANNELS}


# ---------------------------------------------------------------------------------------------
# [SECTION] commands


def compare(exp, got, inp):
    """Fixture tolerances (../shared/fixtures/README.md). Returns a list of failure strings."""
    fails = []
    wm = inp["word_mask"] > 0.5  # [B,W]
    fm = inp["frame_mask"] > 0.5  # [B,T]
    dm = (exp["memory"] - got["memory"]).abs()[wm].max().item()
    dl = (exp["logits"] - got["logits"]).abs().permute(0, 2, 1, 3)[fm].max().item()
    rl = abs(exp["loss"].item() - got["loss"].item()) / abs(exp["loss"].item())
    gm = (exp["greedy"] != got["greedy"]).permute(0, 2, 1)[fm].sum().item()
    print(f"memory max|diff| {dm:.3g}, logits max|diff| {dl:.3g}, loss rel {rl:.3g} "
          f"({got['loss'].item():.6f} vs {exp['loss'].item():.6f}), greedy mismatches {gm}")
    if dm > 1e-4: fails.append(f"memory {dm:.3g}")
    if dl > 1e-4: fails.append(f"logits {dl:.3g}")
    if rl > 1e-4: fails.append(f"loss {rl:.3g}")
    if gm: fails.append(f"greedy {gm} tokens")
    worst = 0.0
    for k in sorted(x for x in exp if x.startswith("grad.")):
        if k not in got:
            fails.append(f"{k} missing")
            continue
        e = exp[k]
        d = (e - got[k]).abs().max().item() / max(1.0, e.abs().max().item())
        worst = max(worst, d)
        if d > 1e-4: fails.append(f"{k} {d:.3g}")
    print(f"{sum(1 for k in exp if k.startswith('grad.'))} gradients, worst scaled max|diff| {worst:.3g}")
    return fails


def cmd_check(args):
    model = load_model(os.path.join(args.fixture, "model.safetensors"))
    inp, _ = read_safetensors(os.path.join(args.fixture, "inputs.safetensors"))
    exp, _ = read_safetensors(os.path.join(args.fixture, "expected.safetensors"))
    got = compute_expected(model, inp)
    fails = compare(exp, got, inp)
    if fails:
        print("FAIL: " + "; ".join(fails[:10]))
        return 1
    print(f"OK: {args.fixture} reproduced within the fixture tolerances")
    return 0


def greedy_margin(model, inp, greedy):
    """Smallest top-1 minus top-2 logit along the greedy path on real frames: a fixture whose
    tokens hinge on a near tie would fail an implementation that is within the logit tolerance."""
    V = model.cfg["bins"]
    tok = torch.cat([torch.full_like(greedy[:, :, :1], V), greedy[:, :, :-1]], dim=-1)
    with torch.no_grad():
        M = model.memory(inp["f0"], inp["f0_mask"], inp["text"], inp["word_pos"], inp["word_mask"])
        top = model.decode(M, inp["word_mask"], tok).topk(2, dim=-1).values  # [B,C,T,2]
    gap = (top[..., 0] - top[..., 1]).permute(0, 2, 1)[inp["frame_mask"] > 0.5]
    return gap.min().item()


def cmd_make_fixture(args):
    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    cfg = small_config(args.ablate)
    model = UpperFace(cfg)
    randomise(model, gen)
    inp = random_inputs(cfg, [9, 6, 2], [24, 17, 5], gen)
    exp = compute_expected(model, inp)
    margin = greedy_margin(model, inp, exp["greedy"])
    print(f"greedy margin (smallest top-1 minus top-2 logit on real frames): {margin:.3g}")
    if margin < 5e-4:  # 5x the logit tolerance
        print(f"FAIL: seed {args.seed} gives a near tie in greedy decoding; choose another --seed")
        return 1
    os.makedirs(args.out, exist_ok=True)
    write_safetensors(os.path.join(args.out, "model.safetensors"), dict(model.state_dict()),
                      {"config": json.dumps(cfg)})
    write_safetensors(os.path.join(args.out, "inputs.safetensors"), inp)
    write_safetensors(os.path.join(args.out, "expected.safetensors"), exp,
                      {"note": "eval mode (no dropout); memory/logits are valid on real words/frames only; "
                               "made by tools/torch_reference.py with torch " + torch.__version__})
    # Round trip through the files: what a reader of the fixture sees.
    return cmd_check(argparse.Namespace(fixture=args.out))


def bench_transformer(args, gen):
    """(model, optimiser, step inputs, loss of one forward) for the transformer's default config."""
    cfg = default_config(args.text_dim)
    model = UpperFace(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4, betas=(0.9, 0.98), eps=1e-9)
    inp = random_inputs(cfg, [args.words] * args.batch, [args.frames] * args.batch, gen)
    return model, opt, lambda: loss_fn(model(inp)[1], inp["targets"], inp["frame_mask"])


def bench_lstm(args, gen):
    """The same for the LSTM baseline: the C++ bench's shapes (every word and frame real, so no
    packing), its RMSprop (Keras' defaults) and its loss, the mean cross-entropy."""
    cfg = lstm_default_config()
    model = LstmBaseline(cfg)
    opt = torch.optim.RMSprop(model.parameters(), lr=1e-3, alpha=0.9, eps=1e-7)
    B, W, T, L, E = args.batch, args.words, args.frames, cfg["f0_frames_per_word"], cfg["text_dim"]
    C, V = len(cfg["channels"]), cfg["bins"]
    n = torch.randint(20, L, (B, W), generator=gen)  # F0 frames per word, as the C++ bench
    f0_mask = (torch.arange(L).expand(B, W, L) < n.unsqueeze(-1)).float()
    x = torch.cat([torch.rand(B, W, L, generator=gen) * f0_mask, f0_mask, torch.randn(B, W, E, generator=gen)], -1)
    word_of = (torch.arange(T) * W // T).expand(B, T).contiguous()  # word w starts at frame w*T/W
    targets = torch.randint(0, V, (B, C, T), generator=gen)
    frame_mask = torch.ones(B, T)
    return model, opt, lambda: loss_fn(model(x, word_of), targets, frame_mask)


def cmd_bench(args):
    torch.set_num_threads(args.threads)
    torch.manual_seed(1)
    gen = torch.Generator().manual_seed(1)
    model, opt, forward = (bench_lstm if args.arch == "lstm" else bench_transformer)(args, gen)
    model.train()  # dropout 0.1 as in training

    def step():
        opt.zero_grad(set_to_none=True)
        loss = forward()
        loss.backward()
        opt.step()
        return loss.item()

    for _ in range(args.warmup):
        step()
    t0, cpu0 = time.perf_counter(), time.process_time()
    for _ in range(args.steps):
        step()
    secs, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    res = {"arch": args.arch, "ipus_per_s": args.batch * args.steps / secs, "seconds": secs,
           "cpu_s_per_ipu": cpu / (args.batch * args.steps), "steps": args.steps,
           "warmup_steps": args.warmup, "batch": args.batch, "words": args.words, "frames": args.frames,
           "threads": torch.get_num_threads(), "params": sum(p.numel() for p in model.parameters()),
           "torch": torch.__version__, "blas": blas_library()}
    if args.json:
        print(json.dumps(res))
    else:
        print(f"PyTorch {torch.__version__} ({res['blas']}), {args.arch}, {res['threads']} threads: "
              f"{res['ipus_per_s']:.2f} IPUs/s ({args.steps} steps of {args.batch} IPUs, {secs:.1f} s)")
    return 0


def blas_library():
    """The BLAS actually mapped into this process (Debian's torch links the libblas alternative)."""
    try:
        with open("/proc/self/maps") as f:
            maps = f.read()
    except OSError:
        return "unknown"
    for name in ("openblas", "blis", "mkl", "atlas"):
        if name in maps:
            return name
    return "reference" if "libblas" in maps else "unknown"


def main():
    p = argparse.ArgumentParser(description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("check", help="reproduce a parity fixture (model/inputs/expected.safetensors)")
    c.add_argument("fixture")
    m = sub.add_parser("make-fixture", help="write a small-config parity fixture, optionally ablated")
    m.add_argument("--out", required=True)
    m.add_argument("--ablate", action="append", default=[], choices=ABLATIONS)
    m.add_argument("--seed", type=int, default=4)
    b = sub.add_parser("bench", help="training IPUs/s of the default config (forward+backward+optimiser)")
    b.add_argument("--arch", choices=("transformer", "lstm"), default="transformer",
                   help="transformer (Adam) or the LSTM baseline (RMSprop)")
    b.add_argument("--threads", type=int, default=2)
    b.add_argument("--batch", type=int, default=32)
    b.add_argument("--words", type=int, default=16)
    b.add_argument("--frames", type=int, default=124)
    b.add_argument("--text-dim", type=int, default=100, help="the transformer's (the LSTM's is 768)")
    b.add_argument("--steps", type=int, default=3)
    b.add_argument("--warmup", type=int, default=1)
    b.add_argument("--json", action="store_true")
    args = p.parse_args()
    try:
        return {"check": cmd_check, "make-fixture": cmd_make_fixture, "bench": cmd_bench}[args.cmd](args)
    except (OSError, ValueError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
