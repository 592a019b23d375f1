"""The PyTorch example trains on mmntp.prepare output and is scored by mmntp.evaluate."""

import pathlib
import sys

import pytest

torch = pytest.importorskip("torch")

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "examples"))
import train_torch  # noqa: E402


def test_example_trains_and_is_scored(fixture):
    scored, losses = train_torch.main([str(fixture["highd"]), "--format", "highd", "--epochs", "40"])
    assert losses[-1] < losses[0], losses
    rows = [r for r in scored["results"]["rows"] if r["model"] == "TorchMLP"]
    rmse = [r for r in rows if r["table"] == "minRMSE" and r.get("K") == 1 and "test_set" not in r]
    assert rmse and all(v is not None and v >= 0 for v in rmse[0]["value"])
    nll = [r for r in rows if r["table"] == "meanNLL"]
    assert nll, "covariances given, so meanNLL is scored"
