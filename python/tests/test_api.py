"""The Python package against the CLI and against independent readings of the same files."""

import csv
import json

import numpy as np
import pytest

import mmntp
from conftest import cli_results, run


def rows_of(rows, model):
    """A model's rows keyed by everything but the value, for comparing two runs."""
    out = {}
    for r in rows:
        if r["model"] != model:
            continue
        key = json.dumps({k: v for k, v in r.items() if k not in ("model", "value")}, sort_keys=True)
        out[key] = r["value"]
    return out


def assert_same_rows(a, b, rel=1e-9):
    assert a.keys() == b.keys()
    assert len(a) >= 10
    for key in a:
        x, y = a[key], b[key]
        assert len(x) == len(y), key
        for u, v in zip(x, y):
            if u is None or v is None:
                assert u is None and v is None, key
            else:
                assert u == pytest.approx(v, rel=rel, abs=1e-12), key


def test_read_matches_the_csv_file(fixture):
    recordings = mmntp.read(fixture["highd"])
    assert len(recordings) == 1
    rec = recordings[0]
    assert rec["frame_rate"] > 0
    # The tracks file read with the csv module: highD's x, y are the box's upper-left corner.
    with open(fixture["highd"] / "01_tracks.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    by_id = {}
    for r in rows:
        by_id.setdefault(int(r["id"]), []).append(r)
    assert len(rec["tracks"]) == len(by_id)
    track = rec["tracks"][0]
    file_rows = by_id[track["id"]]
    assert track["frame"].dtype == np.int64 and len(track["frame"]) == len(file_rows)
    np.testing.assert_array_equal(track["frame"], [int(r["frame"]) for r in file_rows])
    np.testing.assert_allclose(track["x"], [float(r["x"]) for r in file_rows], rtol=0, atol=1e-9)
    np.testing.assert_allclose(track["y"], [float(r["y"]) for r in file_rows], rtol=0, atol=1e-9)
    assert track["neighbours"].shape == (len(file_rows), 8)
    with pytest.raises(ValueError, match="format"):
        mmntp.read(fixture["root"] / "tiny.toml")


def assert_same_dataset(ds, npz):
    for split in ("train", "val", "test"):
        arrays = ds.split(split)
        for key, value in arrays.items():
            np.testing.assert_array_equal(value, npz[f"{split}/{key}"], err_msg=f"{split}/{key}")
    for key, value in ds.statistics.items():
        np.testing.assert_array_equal(value, npz[f"stats/{key}"])


def test_prepare_gives_the_cli_datasets_arrays(fixture, tmp_path):
    # No split named: the CLI's default for highD (cs-lstm), format detected.
    ds = mmntp.prepare(fixture["highd"], out=tmp_path / "ds")
    assert set(ds.counts) == {"train", "val", "test"} and ds.counts["test"] > 0
    npz = np.load(fixture["cli_npz"])
    assert_same_dataset(ds, npz)
    assert list(npz["feature_names"]) == ds.feature_names == mmntp.FEATURE_NAMES
    # The other split by its CLI name gives the CLI's arrays of `prepare --split tracks`,
    # which differ from the default's.
    tracks = mmntp.prepare(fixture["highd"], format="highd", split="tracks", seed=5)
    cli_tracks = tmp_path / "tracks.npz"
    run("prepare", "--format", "highd", fixture["highd"], "--out", tmp_path / "cli-tracks",
        "--split", "tracks", "--seed", 5, "--export-npz", cli_tracks)
    assert_same_dataset(tracks, np.load(cli_tracks))
    assert not np.array_equal(tracks.split("test")["track_id"], ds.split("test")["track_id"])
    with pytest.raises(ValueError, match="cs-lstm"):
        mmntp.prepare(fixture["highd"], split="chronological")
    # The written directory is one the CLI reads and it holds the same windows.
    again = mmntp.load_dataset(tmp_path / "ds")
    np.testing.assert_array_equal(again.split("test")["targets"], ds.split("test")["targets"])
    with pytest.raises(ValueError, match="split"):
        ds.split("nope")


def test_predictor_and_evaluate_give_the_cli_numbers(fixture, tmp_path):
    ds = mmntp.load_dataset(fixture["cli_dataset"])
    test = ds.split("test")
    predictor = mmntp.Predictor(fixture["checkpoint"])
    p = predictor.predict(test)
    n, m = len(test["targets"]), predictor.config["modes"]
    assert p["probabilities"].shape == (n, m)
    assert p["means"].shape == (n, m, 25, 2) and p["covariances"].shape == (n, m, 25, 2, 2)
    np.testing.assert_allclose(p["probabilities"].sum(axis=1), 1.0, atol=1e-5)
    assert (np.diff(p["probabilities"], axis=1) <= 0).all(), "modes come most probable first"
    cov = p["covariances"]
    np.testing.assert_array_equal(cov[..., 0, 1], cov[..., 1, 0])
    assert (np.linalg.det(cov) > 0).all() and (cov[..., 0, 0] > 0).all()

    # Table III is on the val split, as `evaluate --data` scores it: the model's rows there
    # come from its predictions of the val split.
    val = predictor.predict(ds.split("val"))
    cli = cli_results("--checkpoint", fixture["checkpoint"], "--data", fixture["cli_dataset"])
    ours = mmntp.evaluate(p, ds, name="Tiny", validation=val)
    assert "Tiny" in ours["tables"] and "CV" in ours["tables"]
    assert {r["split"] for r in ours["results"]["rows"] if r["model"] == "Tiny"} == {"test", "val"}
    assert_same_rows(rows_of(ours["results"]["rows"], "Tiny"), rows_of(cli, "Tiny"))
    assert_same_rows(rows_of(ours["results"]["rows"], "CV"), rows_of(cli, "CV"), rel=0)
    # A directory works as the ground truth too, and a subset scores the CLI's subset.
    sub = mmntp.evaluate(p, fixture["cli_dataset"], name="Tiny", validation=val, max_samples=7)
    cli_sub = cli_results("--checkpoint", fixture["checkpoint"], "--data", fixture["cli_dataset"],
                          "--max-samples", 7)
    # The CLI predicts the subset in its own batch: f32 sums in another order.
    assert_same_rows(rows_of(sub["results"]["rows"], "Tiny"), rows_of(cli_sub, "Tiny"), rel=1e-6)
    # The other protocol choices by their CLI names give the CLI's numbers.
    other = mmntp.evaluate(p, ds, name="Tiny", validation=val, balance="classes",
                           plausibility_modes="all")
    cli_other = cli_results("--checkpoint", fixture["checkpoint"], "--data", fixture["cli_dataset"],
                            "--balance", "classes", "--plausibility-modes", "all")
    assert_same_rows(rows_of(other["results"]["rows"], "Tiny"), rows_of(cli_other, "Tiny"))
    assert rows_of(other["results"]["rows"], "Tiny") != rows_of(ours["results"]["rows"], "Tiny")
    with pytest.raises(ValueError, match="steps"):
        mmntp.evaluate(p, ds, balance="equal")

    # The same arrays saved by numpy are a prediction file the CLI scores to the same numbers
    # on the test split; a file predicts the scored split only, so it has no Table III rows on
    # val, like the model scored without `validation`.
    f = tmp_path / "theirs.npz"
    np.savez(f, **{k: p[k] for k in ("probabilities", "means", "covariances", "manoeuvres")})
    both = cli_results("--checkpoint", fixture["checkpoint"], "--data", fixture["cli_dataset"],
                       "--predictions", f)
    theirs = rows_of(both, "theirs")
    assert {json.loads(k)["split"] for k in theirs} == {"test"}
    assert_same_rows(theirs, rows_of([r for r in both if r["split"] == "test"], "Tiny"))
    alone = mmntp.evaluate(p, ds, name="theirs")
    assert_same_rows(rows_of(alone["results"]["rows"], "theirs"), theirs)
    assert_same_rows(rows_of(alone["results"]["rows"], "CV"), rows_of(both, "CV"), rel=0)

    with pytest.raises(KeyError, match="means"):
        mmntp.evaluate({"probabilities": p["probabilities"]}, ds)
    bad = dict(p)
    bad["covariances"] = -p["covariances"]
    with pytest.raises(ValueError, match="positive definite"):
        mmntp.evaluate(bad, ds)
