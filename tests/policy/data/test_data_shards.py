"""Resume shards are data, checked against their manifest: a planted file runs no code."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import pytest

from medvla_policy.data.errors import DatagenError
from medvla_policy.data.shards import read_json, read_views, write_manifest, write_views
from tests.policy.data.conftest import make
from tests.policy.data.test_data_pipeline import kill_on_shard_two, rows


class _Planted:
    """Unpickling this writes a file: the proof that a pickle shard ran code."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> Any:
        return (Path.write_text, (self.marker, "ran"))


def test_views_round_trip_and_a_changed_file_is_refused(tmp_path: Path) -> None:
    views = [[b"\x89PNG one", b"\x89PNG two"], [b"", b"x" * 1000]]
    p = tmp_path / "shard-00000.views.arrow"
    write_views(p, views)
    write_manifest([p])
    assert read_views(p) == views
    p.write_bytes(p.read_bytes() + b"\0")
    with pytest.raises(DatagenError, match="does not match its manifest"):
        read_views(p)


def test_a_pickle_in_place_of_a_shard_is_refused_unread(tmp_path: Path) -> None:
    marker = tmp_path / "ran.txt"
    p = tmp_path / "shard-00000.views.arrow"
    p.write_bytes(pickle.dumps(_Planted(marker)))
    with pytest.raises(DatagenError, match="manifest"):
        read_views(p)  # no manifest
    write_manifest([p])  # even with a matching hash, it is not decoded as a pickle
    with pytest.raises(DatagenError, match="not a views file"):
        read_views(p)
    assert not marker.exists()


def test_hostile_json_shards_get_a_clear_error(tmp_path: Path) -> None:
    p = tmp_path / "shard-00000.json"
    p.write_bytes(b"[" * 200_000 + b"]" * 200_000)
    write_manifest([p])
    with pytest.raises(DatagenError, match="not valid JSON"):
        read_json(p)
    p.write_bytes(b'["\xff\xfe"]')
    write_manifest([p])
    with pytest.raises(DatagenError, match="not valid JSON"):
        read_json(p)


@pytest.mark.slow
def test_a_planted_shard_is_made_again_and_runs_no_code(
    small_set: Any, tmp_path: Path, embedder: Any
) -> None:
    out = tmp_path / "planted"
    kill_on_shard_two(out, embedder)
    work = out / ".datagen-work"
    marker = tmp_path / "ran.txt"
    bomb = pickle.dumps(_Planted(marker))
    # a planted views file (the old .pkl name too), and a robot shard changed after it was made
    (work / "render" / "shard-00001.views.arrow").write_bytes(bomb)
    (work / "render" / "shard-00002.pkl").write_bytes(bomb)
    robot = work / "robot" / "shard-00000.json"
    robot.write_text(robot.read_text().replace('"INSERT"', '"E_STOP"'))
    result = make(out, embedder)
    assert not marker.exists()
    # the changed shards were made again; the rest resumed
    assert result.summary.counts.resumed_shards == {"situations": 3, "robot+verify": 1}
    assert [r["target"] for r in rows(out)] == [r["target"] for r in rows(small_set.out)]
