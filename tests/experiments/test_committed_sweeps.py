"""Every committed sweep folder still matches its definition in code, so rerunning its command
resumes it (skips its finished runs) instead of refusing the folder: a preset whose defaults
move (the -cpu fix of the Can collapse) must be pinned back in the sweeps that ran before."""

from __future__ import annotations

from pathlib import Path

import pytest

from pss.experiments.sweep import prepare_folder
from pss.experiments.sweeps import SWEEPS, sweep
from pss.utils.common import read_json

CAMPAIGN = Path(__file__).resolve().parents[2] / "docs" / "campaign"
FOLDERS = sorted(p.parent for p in CAMPAIGN.glob("*/sweep.json"))


@pytest.mark.skipif(not FOLDERS, reason="no committed sweep folders under docs/campaign")
@pytest.mark.parametrize("folder", FOLDERS, ids=[f.name for f in FOLDERS])
def test_committed_sweep_folder_matches_its_definition(folder, tmp_path):
    old = read_json(folder / "sweep.json")
    if old["sweep"] not in SWEEPS:
        pytest.skip(f"sweep '{old['sweep']}' is no longer defined in code")
    copy = tmp_path / folder.name
    copy.mkdir()
    (copy / "sweep.json").write_bytes((folder / "sweep.json").read_bytes())
    # refuses ("a different definition of ...") when any run's resolved config moved
    sw = sweep(old["sweep"])
    prepare_folder(sw, tuple(old["seeds"]), copy)
    # and every committed run is still a run of the sweep (a run dropped from the code would
    # not be compared at all)
    assert {r["id"] for r in old["runs"]} <= {
        r["id"] for r in sw.definition(tuple(old["seeds"]))["runs"]
    }


def test_a_moved_setting_in_a_committed_folder_is_refused(tmp_path):
    """The negative control: the same check refuses a folder whose run differs in one field."""
    import json

    from pss.errors import PSSError

    folder = CAMPAIGN / "can-flow-cpu"
    if not (folder / "sweep.json").exists():
        pytest.skip("docs/campaign/can-flow-cpu is not committed here")
    old = read_json(folder / "sweep.json")
    old["runs"][0]["train"]["bound"] = 1.0  # as if the run had used the fixed -cpu preset
    copy = tmp_path / "can-flow-cpu"
    copy.mkdir()
    (copy / "sweep.json").write_text(json.dumps(old))
    with pytest.raises(PSSError, match="different definition"):
        prepare_folder(sweep("can-flow-cpu"), tuple(old["seeds"]), copy)
