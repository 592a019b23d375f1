"""PyTorch parity check for mmntp-nn checkpoints and predictions.

The PyTorch MMnTP below uses the module names of the authors' code (and of
/work/shared/bench/torch_mmntp.py), so a Rust checkpoint loads with `strict=True` and a torch
`state_dict` saved to safetensors loads in Rust unchanged.

Subcommands:
  export   --config JSON --out FILE.safetensors [--seed S]
           a torch-initialised model saved as safetensors with the Rust metadata keys
  windows  --out IN.json --count B [--seed S] [--obs 15 --features 18]
           random normalised inputs in the `mmntp predict --raw` format
  compare  --checkpoint FILE... --windows IN.json --rust-out OUT.json... [--tol 1e-4]
           loads the checkpoint into torch, predicts in eval mode with the same autoregressive
           decoding, compares with the Rust output; prints one JSON line, exit 1 on mismatch
  loss     --checkpoint FILE --batch BATCH.json [--tol 1e-4]
           the training loss (eval mode: no dropout) of the batch Rust wrote, computed here from
           the paper's and the reference's formulas (the config's time_loss, traj_reduction and
           mtp_winner); compares it with the Rust values in the file; one JSON line, exit 1 on
           mismatch
Needs: torch, safetensors (python package), numpy is not required.
"""
import argparse, json, math, sys
import torch, torch.nn as nn
from safetensors import safe_open
from safetensors.torch import save_file


class PositionalEncoding(nn.Module):
    def __init__(self, d, max_len=100):
        super().__init__()
        pe = torch.zeros(max_len, d)
        pos = torch.arange(max_len).unsqueeze(1).float()
        div = torch.exp(torch.arange(0, d, 2).float() * (-math.log(10000.0) / d))
        pe[:, 0::2], pe[:, 1::2] = torch.sin(pos * div), torch.cos(pos * div)
        self.register_buffer("pe", pe, persistent=False)

    def forward(self, x):
        return x + self.pe[: x.shape[1]]


class MMnTP(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        d, h, ff, L = cfg["d_model"], cfg["heads"], cfg["ff"], cfg["layers"]
        self.cfg = cfg
        self.modes, self.obs, self.pred = cfg["modes"], cfg["obs_len"], cfg["pred_len"]
        self.periods = cfg["change_periods"]
        drop, eps = cfg["dropout"], cfg["layer_norm_eps"]
        self.positional_encoder = PositionalEncoding(d)
        self.drop = nn.Dropout(drop)
        self.encoder_embedding = nn.Linear(cfg["features"], d)
        self.transformer_encoder = nn.TransformerEncoder(
            nn.TransformerEncoderLayer(d, h, ff, drop, batch_first=True, layer_norm_eps=eps), L,
            enable_nested_tensor=False)
        self.decoder_embedding = nn.Linear(2, d)
        self.transformer_decoder = nn.TransformerDecoder(
            nn.TransformerDecoderLayer(d, h, ff, drop, batch_first=True, layer_norm_eps=eps), L)
        per_mode = 1 + 3 * (self.periods + 1) + self.periods
        self.dec_man_fc1 = nn.Linear(self.obs * d, cfg["man_hidden"])
        self.dec_man_fc2 = nn.Linear(cfg["man_hidden"], per_mode * self.modes)
        self.lk_trajectory_fc = nn.Linear(d, 5)
        self.rlc_trajectory_fc = nn.Linear(d, 5)
        self.llc_trajectory_fc = nn.Linear(d, 5)
        self.register_buffer("mask", nn.Transformer.generate_square_subsequent_mask(self.pred), persistent=False)

    def encode(self, x):
        mem = self.transformer_encoder(self.drop(self.positional_encoder(self.encoder_embedding(x))))
        return mem, self.dec_man_fc2(torch.relu(self.dec_man_fc1(mem.flatten(1))))

    def decode(self, mem, y_in):
        n = y_in.shape[1]
        h = self.transformer_decoder(self.drop(self.positional_encoder(self.decoder_embedding(y_in))), mem,
                                     tgt_mask=self.mask[:n, :n])
        r = torch.stack([self.lk_trajectory_fc(h), self.rlc_trajectory_fc(h), self.llc_trajectory_fc(h)], 2)
        return torch.cat([r[..., 1:2], r[..., 0:1], r[..., 3:4].exp(), r[..., 2:3].exp(), r[..., 4:5].tanh()], -1)


def period(cfg, i):
    base = cfg["pred_len"] // cfg["change_periods"]
    start = i * base
    return start, (cfg["pred_len"] - start if i + 1 == cfg["change_periods"] else base)


def per_step(cfg, types, taus):
    """SPEC 1.2 item 8: in period i, round(tau * len) steps of U_i, then U_{i+1}. A tau below 0
    is, by the config's change_time_decoding: "reference" (TrajPred's man_n_timing2man_vector)
    t = clamp(round(tau * len), 0, len), so the whole period is U_{i+1}; "no_change" (and a
    true -1, the MTP modes' sentinel) the whole period is U_i. Checkpoints without the key are
    "no_change"."""
    rule = cfg.get("change_time_decoding", "no_change")
    steps = []
    for i in range(cfg["change_periods"]):
        _, n = period(cfg, i)
        if taus[i] == -1.0 or (taus[i] < 0 and rule == "no_change"):
            k = n
        else:
            k = min(n, max(0, math.floor(taus[i] * n + 0.5)))
        steps += [types[i]] * k + [types[i + 1]] * (n - k)
    return steps


@torch.no_grad()
def predict(model, x, last):
    cfg, B, K, P, C = model.cfg, x.shape[0], model.modes, model.periods + 1, model.periods
    mem, mo = model.encode(x)
    probs = torch.softmax(mo[:, :K], -1)
    types = mo[:, K:K + K * P * 3].reshape(B, K, P, 3).argmax(-1)
    taus = mo[:, K + K * P * 3:].reshape(B, K, C) / 2 + 0.5
    if cfg.get("change_time_decoding", "no_change") == "reference":
        taus = taus.clamp(min=0.0)
    steps = []
    for b in range(B):
        for k in range(K):
            if cfg["variant"] == "mtp":
                types[b, k] = k
                taus[b, k] = -1.0
            steps.append(per_step(cfg, types[b, k].tolist(), taus[b, k].tolist()))
    steps = torch.tensor(steps)  # B*K, T
    R = B * K
    mem = mem.repeat_interleave(K, 0)
    y_in = last.repeat_interleave(K, 0)[:, None, :]
    out = []
    for t in range(model.pred):
        p = model.decode(mem, y_in)[:, -1]  # R, 3, 5
        g = p[torch.arange(R), steps[:, t]]
        out.append(g)
        y_in = torch.cat([y_in, g[:, None, :2]], 1)
    gauss = torch.stack(out, 1).reshape(B, K, model.pred, 5)
    return probs, types, taus, steps.reshape(B, K, -1), gauss


def load_model(path):
    with safe_open(path, framework="pt") as f:
        meta = f.metadata() or {}
        state = {k: f.get_tensor(k) for k in f.keys()}
    cfg = json.loads(meta["mmntp.config"])
    model = MMnTP(cfg)
    model.load_state_dict(state, strict=True)
    model.eval()
    return model


def cmd_export(a):
    cfg = json.loads(a.config)
    torch.manual_seed(a.seed)
    model = MMnTP(cfg)
    f = cfg["features"]
    norm = {"input_min": [0.0] * f, "input_max": [1.0] * f, "target_min": [-0.5, 0.0], "target_max": [0.5, 8.0]}
    state = {k: v.contiguous() for k, v in model.state_dict().items()}
    save_file(state, a.out, metadata={"format": "pt", "mmntp.config": json.dumps(cfg), "mmntp.normalisation": json.dumps(norm)})


def cmd_windows(a):
    g = torch.Generator().manual_seed(a.seed)
    w = torch.rand(a.count, a.obs, a.features, generator=g)
    last = torch.rand(a.count, 2, generator=g) * 0.2 + 0.4
    with open(a.out, "w") as f:
        json.dump({"windows": w.tolist(), "last_displacements": last.tolist()}, f)


def cmd_compare(a):
    torch.set_num_threads(1)
    if len(a.checkpoint) != len(a.rust_out):
        sys.exit("compare: give one --rust-out per --checkpoint")
    results = [compare_one(ckpt, a.windows, out, a.tol) for ckpt, out in zip(a.checkpoint, a.rust_out)]
    for r in results:
        print(json.dumps(r))
    sys.exit(0 if all(r["ok"] for r in results) else 1)


def compare_one(checkpoint, windows, rust_out, tol):
    model = load_model(checkpoint)
    with open(windows) as f:
        inp = json.load(f)
    with open(rust_out) as f:
        rust = json.load(f)["predictions"]
    x = torch.tensor(inp["windows"], dtype=torch.float32)
    last = torch.tensor(inp["last_displacements"], dtype=torch.float32)
    probs, types, taus, steps, gauss = predict(model, x, last)
    worst = {"probability": 0.0, "change_time": 0.0, "gaussian": 0.0}
    mismatches = []
    if len(rust) != x.shape[0]:
        mismatches.append(f"{len(rust)} Rust predictions for {x.shape[0]} windows")
    for b, pred in enumerate(rust[: x.shape[0]]):
        for j, k in enumerate(pred["modes"]):
            worst["probability"] = max(worst["probability"], abs(pred["mode_probabilities"][j] - probs[b, k].item()))
            if pred["manoeuvre_types"][j] != types[b, k].tolist():
                mismatches.append(f"window {b} mode {k}: types {pred['manoeuvre_types'][j]} vs {types[b, k].tolist()}")
            if pred["step_manoeuvres"][j] != steps[b, k].tolist():
                mismatches.append(f"window {b} mode {k}: per-step manoeuvres differ")
            dt = (torch.tensor(pred["change_times"][j]) - taus[b, k]).abs().max().item()
            worst["change_time"] = max(worst["change_time"], dt)
            dg = (torch.tensor(pred["gaussians"][j]) - gauss[b, k]).abs().max().item()
            worst["gaussian"] = max(worst["gaussian"], dg)
    for what, v in worst.items():
        if not v <= tol:
            mismatches.append(f"max |{what} difference| {v:.3g} > {tol}")
    return {"checkpoint": checkpoint, "ok": not mismatches, "max_abs_diff": worst, "windows": int(x.shape[0]),
            "modes": model.modes, "mismatches": mismatches[:10]}


def bivariate_nll(g, y):
    """-log N(y; mu, Sigma) of bivariate Gaussians g = (mu_x, mu_y, s_x, s_y, rho), per element."""
    g, y = g.double(), y.double()
    dx, dy = (y[..., 0] - g[..., 0]) / g[..., 2], (y[..., 1] - g[..., 1]) / g[..., 3]
    one = 1 - g[..., 4] ** 2
    z = dx ** 2 + dy ** 2 - 2 * g[..., 4] * dx * dy
    return torch.log(2 * math.pi * g[..., 2] * g[..., 3] * torch.sqrt(one)) + z / (2 * one)


def reduce_steps(cfg, nll):
    """Eq. 3 is -log prod_t: the sum over the steps ("sum"); the reference code's mean ("mean").
    Checkpoints without the key are "mean"."""
    per_sample = nll.sum(1) if cfg.get("traj_reduction", "mean") == "sum" else nll.mean(1)
    return per_sample.mean()


@torch.no_grad()
def training_loss(model, batch):
    """The two loss terms of a batch Rust wrote, as floats."""
    traj, man = loss_terms(model, batch)
    return traj.item(), man.item()


def loss_terms(model, batch):
    """The trajectory and manoeuvre loss terms (tensors, with gradients) of a batch: `inputs`
    B x obs x F, `decoder_inputs` and `targets` B x T x 2 (normalised displacements),
    `labels` B x T, `man_types` B x (C+1), `man_times` and `time_mask` B x C, `target_range`
    2; lists or tensors. Also what python/examples/train_ddp.py trains with."""
    cfg = model.cfg
    x = torch.as_tensor(batch["inputs"])
    dec_in = torch.as_tensor(batch["decoder_inputs"])
    y = torch.as_tensor(batch["targets"])
    B, T, K, P, C = x.shape[0], model.pred, model.modes, model.periods + 1, model.periods
    mem, mo = model.encode(x)
    heads = model.decode(mem, dec_in)  # B, T, 3, 5
    ce = nn.functional.cross_entropy
    if cfg["variant"] == "mtp":
        g = heads[:, :, :K]  # mode k = head k
        truth, ends = y.sum(1), g[..., :2].sum(1)  # B, 2 and B, K, 2
        rule = cfg.get("mtp_winner", "normalised")
        if rule == "reference":  # TrajPred's DMTP: L1 of the last step's displacement
            winners = (g[:, -1, :, :2] - y[:, -1, None]).abs().sum(-1).argmin(1)
        else:
            scale = torch.as_tensor(batch["target_range"] if rule == "metres" else [1.0, 1.0])
            winners = ((ends - truth[:, None]).abs() * scale).sum(-1).argmin(1)
        traj = reduce_steps(cfg, bivariate_nll(g[torch.arange(B), :, winners], y))
        man = ce(mo[:, :K], winners)
        return traj, man
    labels = torch.as_tensor(batch["labels"]).reshape(B, T)
    sel = heads.gather(2, labels[:, :, None, None].expand(B, T, 1, 5))[:, :, 0]
    traj = reduce_steps(cfg, bivariate_nll(sel, y))
    logits = mo[:, K:K + K * P * 3].reshape(B, K, P, 3)
    types = torch.as_tensor(batch["man_types"]).reshape(B, P)
    type_ce = ce(logits.permute(0, 3, 1, 2), types[:, None, :].expand(B, K, P), reduction="none").sum(-1)
    winners = type_ce.argmin(1)
    l_u = type_ce[torch.arange(B), winners].mean()
    l_p = ce(mo[:, :K], winners)
    raw = mo[:, K + K * P * 3:].reshape(B, K, C)[torch.arange(B), winners]  # B, C
    v, mask = torch.as_tensor(batch["man_times"]), torch.as_tensor(batch["time_mask"])
    rule = cfg.get("time_loss", "normalised_squared")
    if rule == "paper":  # eq. 7: ||V - V^||_2 over the periods with a change
        l_v = torch.linalg.vector_norm((raw / 2 + 0.5 - v) * mask, dim=1).mean()
    elif rule == "reference":  # TrajPred MTPM_loss: MSE of the times in frames, summed over periods
        lens = torch.tensor([float(period(cfg, i)[1]) for i in range(C)])
        frames_pred, frames_true = (raw / 2 + 0.5) * lens, v * lens
        l_v = (((frames_pred - frames_true) ** 2) * (mask != 0)).sum(-1).mean()
    else:
        l_v = (((raw / 2 + 0.5 - v) ** 2) * mask).sum(-1).mean()
    return traj, l_p + l_u + l_v


def cmd_loss(a):
    torch.set_num_threads(1)
    model = load_model(a.checkpoint)
    with open(a.batch) as f:
        batch = json.load(f)
    traj, man = training_loss(model, batch)
    rust = batch["rust"]
    diffs = {"trajectory": abs(traj - rust["trajectory"]), "manoeuvre": abs(man - rust["manoeuvre"]),
             "total": abs(traj + man - rust["total"])}
    scale = {"trajectory": abs(traj), "manoeuvre": abs(man), "total": abs(traj + man)}
    bad = [k for k in diffs if not diffs[k] <= a.tol * max(1.0, scale[k])]
    print(json.dumps({"checkpoint": a.checkpoint, "ok": not bad, "torch": {"trajectory": traj, "manoeuvre": man},
                      "rust": rust, "abs_diff": diffs, "mismatches": bad}))
    sys.exit(0 if not bad else 1)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("export"); e.add_argument("--config", required=True); e.add_argument("--out", required=True)
    e.add_argument("--seed", type=int, default=0)
    w = sub.add_parser("windows"); w.add_argument("--out", required=True); w.add_argument("--count", type=int, default=4)
    w.add_argument("--seed", type=int, default=1); w.add_argument("--obs", type=int, default=15)
    w.add_argument("--features", type=int, default=18)
    c = sub.add_parser("compare"); c.add_argument("--checkpoint", required=True, nargs="+"); c.add_argument("--windows", required=True)
    c.add_argument("--rust-out", required=True, nargs="+"); c.add_argument("--tol", type=float, default=1e-4)
    lo = sub.add_parser("loss"); lo.add_argument("--checkpoint", required=True); lo.add_argument("--batch", required=True)
    lo.add_argument("--tol", type=float, default=1e-4)
    a = ap.parse_args()
    {"export": cmd_export, "windows": cmd_windows, "compare": cmd_compare, "loss": cmd_loss}[a.cmd](a)


if __name__ == "__main__":
    main()
