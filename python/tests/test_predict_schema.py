"""Every JSON `mmntp predict` writes validates against docs/predict.schema.json, and its
times, manoeuvre names and covariances say what the schema says they do."""

import json

import numpy as np
import pytest

import mmntp
from conftest import ROOT, run

jsonschema = pytest.importorskip("jsonschema")

SCHEMA = json.loads((ROOT / "docs" / "predict.schema.json").read_text())
NAMES = ["LK", "RLC", "LLC"]


def validate(doc):
    jsonschema.Draft202012Validator.check_schema(SCHEMA)
    jsonschema.Draft202012Validator(SCHEMA).validate(doc)


def test_recording_mode_output(fixture, tmp_path):
    out = tmp_path / "p.json"
    run("predict", "--checkpoint", fixture["checkpoint"], "--format", "highd", fixture["highd"],
        "--out", out)
    doc = json.loads(out.read_text())
    validate(doc)
    rec = mmntp.read(fixture["highd"])[0]
    assert doc["frame_rate_hz"] == rec["frame_rate"]
    assert doc["time_s"] == pytest.approx(doc["frame"] / rec["frame_rate"])
    np.testing.assert_allclose(doc["step_offsets_s"], 0.2 * np.arange(1, 26))
    np.testing.assert_allclose(doc["step_times_s"], doc["time_s"] + 0.2 * np.arange(1, 26))
    assert doc["vehicles"], "the busiest frame has vehicles"
    predictor = mmntp.Predictor(fixture["checkpoint"])
    periods = predictor.config["change_periods"]
    for v in doc["vehicles"]:
        for m in v["modes"]:
            assert m["manoeuvre_type_names"] == [NAMES[c] for c in m["manoeuvre_types"]]
            assert m["step_manoeuvre_names"] == [NAMES[c] for c in m["step_manoeuvres"]]
            steps = m["step_manoeuvres"]
            for i in range(periods):
                same = m["manoeuvre_types"][i] == m["manoeuvre_types"][i + 1]
                assert (m["change_times"][i] == -1) == same
                assert (m["change_times_s"][i] == -1) == same
                if not same:
                    # Step t (at (t + 1) * 0.2 s) is the first of the new type: the period's
                    # steps before it keep the old type.
                    t = round(m["change_times_s"][i] / 0.2) - 1
                    start = i * (25 // periods)
                    end = 25 if i + 1 == periods else start + 25 // periods
                    assert start <= t <= end
                    assert all(s == m["manoeuvre_types"][i] for s in steps[start:t])
                    assert all(s == m["manoeuvre_types"][i + 1] for s in steps[t:end])
            for key in ("covariances_road", "covariances"):
                c = np.array(m[key])
                assert c.shape == (25, 2, 2)
                np.testing.assert_array_equal(c[:, 0, 1], c[:, 1, 0])
                assert (np.linalg.det(c) > 0).all()
            # highD's file frame is the image frame: var_x is the longitudinal variance.
            road, file = np.array(m["covariances_road"]), np.array(m["covariances"])
            np.testing.assert_allclose(file[:, 0, 0], road[:, 1, 1], rtol=1e-12)
            np.testing.assert_allclose(file[:, 1, 1], road[:, 0, 0], rtol=1e-12)

    # `--out -` writes the same document to standard output.
    again = run("predict", "--checkpoint", fixture["checkpoint"], "--format", "highd",
                fixture["highd"], "--out", "-")
    assert json.loads(again.stdout) == doc


def test_windows_mode_output(fixture, tmp_path):
    test = mmntp.load_dataset(fixture["cli_dataset"]).split("test")
    windows = {
        "windows": test["inputs"][:3].tolist(),
        "last_displacements": test["history"][:3, -1].tolist(),
    }
    f = tmp_path / "w.json"
    f.write_text(json.dumps(windows))
    for extra in ([], ["--raw"]):
        out = tmp_path / "p.json"
        run("predict", "--checkpoint", fixture["checkpoint"], "--windows", f, "--out", out, *extra)
        doc = json.loads(out.read_text())
        validate(doc)
        assert len(doc["predictions"]) == 3
    with pytest.raises(jsonschema.ValidationError):
        doc["schema_version"] = 1
        validate(doc)
