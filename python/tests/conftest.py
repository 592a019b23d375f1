"""Shared fixtures: a simulated highD recording, its dataset and a tiny trained checkpoint,
made once per session through the `mmntp` binary (MMNTP_BIN, else ../target/debug/mmntp)."""

import json
import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]

TINY_CONFIG = """\
[model]
d_model = 8
heads = 2
ff = 8
layers = 1
modes = 2
man_hidden = 8
[training]
epochs = 1
batch_size = 16
max_train_samples = 32
max_val_samples = 8
threads = 1
"""


def mmntp_bin():
    path = os.environ.get("MMNTP_BIN") or str(ROOT / "target" / "debug" / "mmntp")
    if not pathlib.Path(path).exists():
        pytest.fail(f"no mmntp binary at {path}: build it (cargo build -p mmntp-cli) or set MMNTP_BIN")
    return path


def run(*args):
    """Runs the mmntp binary; fails the test with its stderr when it fails."""
    out = subprocess.run([mmntp_bin(), *map(str, args)], capture_output=True, text=True)
    if out.returncode != 0:
        pytest.fail(f"mmntp {' '.join(map(str, args))} failed:\n{out.stderr}")
    return out


@pytest.fixture(scope="session")
def fixture(tmp_path_factory):
    root = tmp_path_factory.mktemp("mmntp")
    highd = root / "highd"
    run("simulate", "--out", highd, "--recordings", 1, "--minutes", 1.5, "--profile", "motorway",
        "--lanes", 2, "--seed", 3)
    cli_ds = root / "cli-ds"
    npz = root / "cli.npz"
    run("prepare", "--format", "highd", highd, "--out", cli_ds, "--export-npz", npz)
    config = root / "tiny.toml"
    config.write_text(TINY_CONFIG)
    run_dir = root / "run"
    run("train", "--data", cli_ds, "--out", run_dir, "--config", config, "--name", "Tiny")
    return {
        "root": root,
        "highd": highd,
        "cli_dataset": cli_ds,
        "cli_npz": npz,
        "checkpoint": run_dir / "last.safetensors",
    }


def cli_results(*args):
    """`mmntp evaluate ... --json -`: the rows of results.json."""
    out = run("evaluate", *args, "--json", "-")
    return json.loads(out.stdout)["rows"]
