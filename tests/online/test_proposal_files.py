"""Which files beside a configuration are its proposals (runtime.proposal_files): the names
a client may give to the control socket's ``apply``, nothing else."""

from __future__ import annotations

import os

import pytest

from runtime.proposal_files import MAX_BYTES, listing, loop_of, resolve

LOOPS = {"tic1": None, "fic3": None}


@pytest.fixture
def folder(tmp_path):
    d = tmp_path / "etc"
    d.mkdir()
    cfg = d / "plant.yaml"
    cfg.write_text("scan: {period: 0.1}\n")
    for name in ("plant.tic1.proposal.yaml", "plant.tic1.hand.proposal.yaml",
                 "plant.fic3.proposal.yaml", "plant.nope.proposal.yaml",   # no such loop
                 "other.tic1.proposal.yaml", "plant.tic1.proposal.yml",
                 ".plant.tic1.proposal.yaml", "plant.yaml.bak"):
        (d / name).write_text("loops: {}\n")
    (tmp_path / "x.yaml").write_text("loops: {}\n")
    os.symlink(tmp_path / "x.yaml", d / "plant.tic1.link.proposal.yaml")
    (d / "plant.tic1.dir.proposal.yaml").mkdir()
    (d / "plant.tic1.big.proposal.yaml").write_bytes(b"#" * (MAX_BYTES + 1))
    return cfg


def test_the_listing_has_the_pattern_regular_files_of_running_loops_only(folder):
    got = listing(folder, LOOPS)
    assert [(p["name"], p["loop"]) for p in got] == [
        ("plant.fic3.proposal.yaml", "fic3"), ("plant.tic1.hand.proposal.yaml", "tic1"),
        ("plant.tic1.proposal.yaml", "tic1")]
    assert [p["name"] for p in listing(folder, LOOPS, "fic3")] == ["plant.fic3.proposal.yaml"]
    assert all(p["bytes"] == 10 and p["mtime"] > 0 for p in got)
    assert loop_of(folder, "plant.tic1.a.b.proposal.yaml", LOOPS) == "tic1"
    assert loop_of(folder, "plant.tic1.proposal.yaml/../x", LOOPS) is None


def test_resolve_accepts_a_listed_name_only(folder):
    assert resolve(folder, LOOPS, "plant.tic1.proposal.yaml", "tic1") == \
        folder.parent / "plant.tic1.proposal.yaml"
    for bad in ("../x.yaml", str(folder.parent / "plant.tic1.proposal.yaml"),
                "plant.tic1.link.proposal.yaml", "plant.tic1.dir.proposal.yaml",
                "plant.tic1.big.proposal.yaml", "other.tic1.proposal.yaml", "", None, 3):
        with pytest.raises(ValueError):
            resolve(folder, LOOPS, bad)
    with pytest.raises(ValueError, match=r"^'plant.tic1.proposal.yaml' is not a proposal for "
                                         r"loop fic3 beside plant.yaml \(listed: plant.fic3"):
        resolve(folder, LOOPS, "plant.tic1.proposal.yaml", "fic3")
