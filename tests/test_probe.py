"""The low-noise proxies (eval/probe.py): cross-validated state probe and held-out action error, on real demos."""

import json
import sys

import numpy as np
import pytest

from eval.probe import linear_probe_r2, markdown, run_probe
from test_features import shared_demos


def test_linear_probe_r2_on_known_relations():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((400, 8))
    groups = np.repeat(np.arange(10), 40)
    linear = x @ rng.standard_normal((8, 3))
    assert linear_probe_r2(x, linear, groups) == pytest.approx(1.0, abs=1e-3)
    assert linear_probe_r2(x, rng.standard_normal((400, 3)), groups) < 0.05  # noise: nothing to explain
    half = np.concatenate([linear[:, :1], rng.standard_normal((400, 1))], axis=1)  # one dim explained, one not
    assert 0.4 < linear_probe_r2(x, half, groups) < 0.55
    with pytest.raises(ValueError, match="2 episodes"):
        linear_probe_r2(x, linear, np.zeros(400))


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    return shared_demos(tmp_path_factory)


def test_probe_rows_on_tiny_demos(demos, tmp_path, capsys):
    overrides = ["image_size=64", "encoder_image_size=32", "bc_epochs=3", "history_window=1"]
    rows = run_probe(["state", "blind", "random:vit_tiny_patch16"], str(demos), "metaworld", ["drawer-open"],
                     overrides=overrides, heldout_fraction=0.5, cache_dir=str(tmp_path / "cache"))
    by_name = {r["encoder"]: r for r in rows}
    assert len(rows) == 4 and list(by_name)[-1] == "pixels (control)"
    assert all(r["episodes"] == 2 and r["heldout_episodes"] == 1 for r in rows)
    # With 2 episodes the per-episode constants (goal, object start) of the held-out fold cannot be learnt from the
    # other episode, but the state still explains its own moving parts better than any image encoder does.
    state = by_name["state (control)"]["probe_r2"]
    assert state > by_name["blind (control)"]["probe_r2"] and all(state >= r["probe_r2"] for r in rows)
    assert by_name["blind (control)"]["probe_r2"] <= 0.0  # a constant explains nothing
    for row in rows:
        assert np.isfinite(row["heldout_action_error"]) and row["heldout_action_error"] > 0
    assert "| drawer-open | pixels (control) |" in markdown(rows)

    # The command line (`stp probe`) prints the same table.
    from stp.cli import main

    out = tmp_path / "rows.json"
    argv = ["probe", "--encoder", "state", "--demos", str(demos), "--suite", "metaworld", "--task", "drawer-open",
            "--heldout-fraction", "0.5", "--json", str(out)] + [a for o in overrides for a in ("--set", o)]
    assert main(argv) == 0
    assert "| drawer-open | state (control) |" in capsys.readouterr().out
    assert [r["encoder"] for r in json.loads(out.read_text())] == ["state (control)", "pixels (control)"]
