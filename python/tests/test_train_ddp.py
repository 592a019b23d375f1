"""examples/train_ddp.py: two gloo processes train the model for a few steps; the checkpoint
loads in mmntp and mmntp predicts what PyTorch predicts with it."""

import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("safetensors")

import mmntp  # noqa: E402

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"
sys.path.insert(0, str(EXAMPLES))
import train_ddp  # noqa: E402  (also puts torch_parity on the path)
import torch_parity  # noqa: E402


def test_two_gloo_processes_train_a_checkpoint_mmntp_predicts_the_same(fixture, tmp_path):
    checkpoint = tmp_path / "ddp.safetensors"
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
               str(EXAMPLES / "train_ddp.py"), str(fixture["highd"]), "--format", "highd",
               "--out", str(checkpoint), "--steps", "4", "--batch-size", "8", "--modes", "3",
               "--d-model", "8", "--heads", "2", "--ff", "8", "--man-hidden", "8"]
    out = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "(2 processes, 4 steps)" in out.stdout, out.stdout
    gap = float(re.search(r"replicas differ by at most (\S+)", out.stdout).group(1))
    assert gap == 0.0, out.stdout
    losses = [float(v) for v in re.findall(r"loss (\S+)", out.stdout)]
    assert len(losses) == 4 and all(np.isfinite(losses)), out.stdout

    dataset = mmntp.prepare(str(fixture["highd"]), format="highd")
    test = dataset.split("test")
    assert len(test["inputs"]) > 0
    ours = mmntp.Predictor(str(checkpoint)).predict(test)

    model = torch_parity.load_model(str(checkpoint))
    x, last = train_ddp.model_inputs(test, dataset.statistics)
    probs, _, _, _, gauss = torch_parity.predict(model, x, last)
    stats = dataset.statistics
    lo = torch.tensor(np.asarray(stats["target_min"], dtype=np.float64))
    span = torch.tensor(np.asarray(stats["target_max"], dtype=np.float64)) - lo
    positions = (gauss[..., :2].double() * span + lo).cumsum(2).numpy()  # B, K, T, 2 metres
    n, m = ours["probabilities"].shape
    assert (n, m) == (x.shape[0], 3)
    for b in range(n):
        for j in range(m):
            k = int(ours["mode_index"][b, j])
            assert abs(ours["probabilities"][b, j] - float(probs[b, k])) <= 1e-4
            np.testing.assert_allclose(ours["means"][b, j], positions[b, k], rtol=1e-4, atol=1e-4)
