"""Train the MMnTP model in PyTorch on several processes (DistributedDataParallel) and write a
checkpoint that `mmntp predict`, `mmntp evaluate` and `mmntp.Predictor` load as they are.

    torchrun --nproc_per_node 2 examples/train_ddp.py RECORDINGS --format highd --out model.safetensors
    torchrun --nproc_per_node 2 examples/train_ddp.py --npz windows.npz --out model.safetensors

Multi-node and GPU runs are torchrun's job (`--nnodes`, `--rdzv-endpoint`); on GPUs the
backend is NCCL, on CPUs gloo. Without torchrun the script trains in one process.

The windows are `mmntp.prepare`'s arrays (or `mmntp prepare --export-npz`'s, the same arrays),
normalised with the training split's statistics, which the checkpoint stores as mmntp does.
The model is the PyTorch MMnTP of mmntp's parity check (`crates/mmntp-nn/python/torch_parity.py`:
the authors' module names, so the tensor names are mmntp's), in the paper's form (per-step
displacements, no CV residual, no prior) and trained with the paper's losses: the MMP loss
(`--variant mmntp`) or the MTP ablation's (`--variant mtp`; `--modes 1` is the plain
encoder-decoder). Each process takes every `world`-th window of one shuffled order per epoch;
DistributedDataParallel averages the gradients, so the run is the single-process run with a
`world` times larger batch.
"""

import argparse
import json
import os
import pathlib
import sys

import numpy as np
import torch
import torch.distributed as dist
from safetensors.torch import save_file

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "crates" / "mmntp-nn" / "python"))
import torch_parity  # noqa: E402  (the PyTorch MMnTP and its losses)

SPLITS = ("train", "val", "test")
STAT_KEYS = ("input_min", "input_max", "target_min", "target_max")


def model_config(args, features=18, obs=15, pred=25, periods=2):
    """Every key of mmntp's `ModelConfig`, in the paper's form."""
    return {
        "d_model": args.d_model, "heads": args.heads, "ff": args.ff, "layers": args.layers,
        "modes": args.modes, "features": features, "obs_len": obs, "pred_len": pred,
        "change_periods": periods, "man_hidden": args.man_hidden, "dropout": args.dropout,
        "layer_norm_eps": 1e-5, "variant": args.variant, "traj_nll": "paper", "cv_residual": False,
        "anchor": "displacement", "distances": "metres", "time_loss": "paper",
        "traj_reduction": "sum", "mtp_winner": "metres", "change_time_decoding": "reference",
        "prior": "none",
    }


def load_windows(args):
    """(splits, statistics): per split a dict of arrays, and the training split's min-max."""
    if args.npz:
        z = np.load(args.npz)
        splits = {s: {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith(s + "/")} for s in SPLITS}
        stats = {k: z["stats/" + k] for k in STAT_KEYS}
        return splits, stats
    import mmntp

    dataset = mmntp.prepare(args.recordings, format=args.format)
    return {s: dataset.split(s) for s in SPLITS}, dataset.statistics


def scale(x, lo, hi):
    """mmntp's min-max rule: (x - min) / (max - min), 0 for a constant channel."""
    x, lo, hi = (np.asarray(a, dtype=np.float64) for a in (x, lo, hi))
    span = hi - lo
    return np.where(span > 0, (x - lo) / np.where(span > 0, span, 1.0), 0.0).astype(np.float32)


def model_inputs(split, stats):
    """The encoder inputs and the decoder's first input of every window of a split."""
    x = scale(split["inputs"], stats["input_min"], stats["input_max"])
    last = scale(split["history"][:, -1, :], stats["target_min"], stats["target_max"])
    return torch.from_numpy(x), torch.from_numpy(last)


def batches(split, stats, cfg):
    """The tensors of `torch_parity.loss_terms` for every window of a split (teacher forcing:
    the decoder sees the last observed displacement, then the true displacements)."""
    x, last = model_inputs(split, stats)
    y = torch.from_numpy(scale(split["targets"], stats["target_min"], stats["target_max"]))
    times = torch.from_numpy(np.asarray(split["man_times"], dtype=np.float32))
    return {
        "inputs": x,
        "decoder_inputs": torch.cat([last[:, None, :], y[:, :-1]], 1),
        "targets": y,
        "labels": torch.from_numpy(np.asarray(split["labels"][:, -cfg["pred_len"]:], dtype=np.int64)),
        "man_types": torch.from_numpy(np.asarray(split["man_types"], dtype=np.int64)),
        "man_times": times.clamp(min=0.0),
        "time_mask": (times >= 0).float(),
    }


class Loss(torch.nn.Module):
    """The model behind a forward() that DistributedDataParallel can wrap: the loss of a batch."""

    def __init__(self, model, target_range):
        super().__init__()
        self.model = model
        self.target_range = target_range

    def forward(self, batch):
        traj, man = torch_parity.loss_terms(self.model, {**batch, "target_range": self.target_range})
        return traj + man


def save_checkpoint(path, model, cfg, stats):
    """safetensors with mmntp's metadata keys, written to a temporary file and renamed."""
    path = pathlib.Path(path)
    norm = {k: [float(v) for v in np.asarray(stats[k])] for k in STAT_KEYS}
    state = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    save_file(state, str(tmp), metadata={
        "format": "pt", "mmntp.config": json.dumps(cfg), "mmntp.normalisation": json.dumps(norm)})
    os.replace(tmp, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recordings", nargs="?", help="recordings for mmntp.prepare")
    ap.add_argument("--format", default=None, help="their format (default: detected)")
    ap.add_argument("--npz", help="windows from `mmntp prepare --export-npz` instead")
    ap.add_argument("--out", required=True, help="checkpoint to write (.safetensors)")
    ap.add_argument("--steps", type=int, default=1000, help="optimiser steps")
    ap.add_argument("--batch-size", type=int, default=32, help="windows per process and step")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variant", choices=("mmntp", "mtp"), default="mmntp")
    ap.add_argument("--modes", type=int, default=6)
    ap.add_argument("--d-model", type=int, default=64)
    ap.add_argument("--heads", type=int, default=4)
    ap.add_argument("--ff", type=int, default=128)
    ap.add_argument("--layers", type=int, default=1)
    ap.add_argument("--man-hidden", type=int, default=256)
    ap.add_argument("--dropout", type=float, default=0.0)
    args = ap.parse_args(argv)
    if (args.recordings is None) == (args.npz is None):
        ap.error("give RECORDINGS or --npz, not both")

    distributed = "WORLD_SIZE" in os.environ
    if distributed:
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    rank, world = (dist.get_rank(), dist.get_world_size()) if distributed else (0, 1)
    torch.set_num_threads(1 if distributed else torch.get_num_threads())

    splits, stats = load_windows(args)
    cfg = model_config(args, features=splits["train"]["inputs"].shape[2],
                       obs=splits["train"]["inputs"].shape[1], pred=splits["train"]["targets"].shape[1])
    train = batches(splits["train"], stats, cfg)
    n = train["inputs"].shape[0]
    if n == 0:
        sys.exit("no training windows")
    target_range = [float(hi - lo) for lo, hi in zip(stats["target_min"], stats["target_max"])]

    torch.manual_seed(args.seed)  # the same initial weights on every process
    model = torch_parity.MMnTP(cfg)
    loss = Loss(model, target_range)
    if distributed:
        loss = torch.nn.parallel.DistributedDataParallel(loss)
    optimiser = torch.optim.Adam(model.parameters(), lr=args.lr)
    order = torch.randperm(n, generator=torch.Generator().manual_seed(args.seed))
    per_step = args.batch_size * world
    cursor, epoch, history = 0, 0, []
    model.train()
    for step in range(args.steps):
        if cursor + per_step > n:
            epoch += 1
            order = torch.randperm(n, generator=torch.Generator().manual_seed(args.seed + epoch))
            cursor = 0
        mine = order[cursor:cursor + per_step][rank::world]
        cursor += per_step
        value = loss({k: v[mine] for k, v in train.items()})
        optimiser.zero_grad()
        value.backward()
        optimiser.step()
        reported = value.detach().clone()
        if distributed:
            dist.all_reduce(reported)
            reported /= world
        history.append(float(reported))
        if rank == 0 and (step + 1) % max(1, args.steps // 10) == 0:
            print(f"step {step + 1}/{args.steps}: loss {history[-1]:.4f}", flush=True)
    if distributed:
        # DistributedDataParallel keeps the replicas equal: check it before saving one.
        flat = torch.cat([p.detach().flatten() for p in model.parameters()])
        spread = [flat.clone(), -flat.clone()]
        for t in spread:
            dist.all_reduce(t, op=dist.ReduceOp.MAX)
        gap = float((spread[0] + spread[1]).max())  # max over ranks - min over ranks
        if rank == 0:
            print(f"replicas differ by at most {gap:.3g}", flush=True)
    if rank == 0:
        save_checkpoint(args.out, model, cfg, stats)
        print(f"wrote {args.out} ({world} processes, {args.steps} steps)", flush=True)
    if distributed:
        dist.barrier()
        dist.destroy_process_group()
    return model, history


if __name__ == "__main__":
    main()
