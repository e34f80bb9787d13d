"""Rerun's web viewer files, copied from a viewer server bound to 127.0.0.1 that is gone afterwards."""

from __future__ import annotations

import subprocess

import pytest

from logs.rerun_web import REQUIRED, web_viewer_assets

pytestmark = pytest.mark.slow   # starts rerun's server and copies ~40 MB of Wasm


def _rerun_servers() -> list[str]:
    out = subprocess.run(["ps", "-eo", "pid,args"], capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if "--serve-web" in line and "rerun" in line]


def test_the_viewer_files_are_copied_once_and_no_server_is_left(tmp_path):
    before = _rerun_servers()
    folder = web_viewer_assets(tmp_path)
    for name in REQUIRED:
        assert (folder / name).stat().st_size > 0
    assert (folder / "re_viewer_bg.wasm").read_bytes()[:4] == b"\0asm"
    assert "WebHandle" in (folder / "re_viewer.js").read_text()
    assert _rerun_servers() == before
    stamp = (folder / "re_viewer_bg.wasm").stat().st_mtime_ns
    assert web_viewer_assets(tmp_path) == folder                      # the cache is used
    assert (folder / "re_viewer_bg.wasm").stat().st_mtime_ns == stamp
    assert [p.name for p in tmp_path.iterdir()] == [folder.name]      # no staging folder left behind
