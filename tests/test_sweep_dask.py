"""The Dask executor: a real ``dask.distributed`` LocalCluster of two worker processes
gives the very cells the local executor gives; an unreachable scheduler fails within
seconds naming its address; without Dask installed the error says how to install it."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sweep_support import tiny_table, write_suite

from spoofbench.errors import ConfigError
from spoofbench.sweep import load_suite, run_sweep

REPO = Path(__file__).resolve().parents[1]


def _cells(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in (out / "cells").glob("*.json")}


def test_a_local_cluster_of_two_processes_gives_the_local_executors_cells(
    tmp_path, highway_short, cache_dir
):
    pytest.importorskip("distributed")
    suite = load_suite(write_suite(tmp_path, "both", tiny_table(highway_short)))
    local = run_sweep(
        suite, out=tmp_path / "local", workers=2, cache_dir=str(cache_dir), progress=False
    )
    dask = run_sweep(
        suite,
        out=tmp_path / "dask",
        executor="dask",
        workers=2,
        cache_dir=str(cache_dir),
        progress=False,
        figures=False,
    )
    assert (local.executor, local.workers) == ("local", 2)
    assert (dask.executor, dask.workers) == ("dask", 2)
    assert dask.cells_computed == local.cells_computed == len(suite.plan().cells)
    assert _cells(tmp_path / "dask") == _cells(tmp_path / "local")
    assert (tmp_path / "dask" / "curves.csv").read_bytes() == (
        tmp_path / "local" / "curves.csv"
    ).read_bytes()


def test_an_unreachable_scheduler_fails_fast_naming_its_address(tmp_path, highway_short):
    pytest.importorskip("distributed")
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    suite = load_suite(write_suite(tmp_path, "far", tiny_table(highway_short)))
    start = time.monotonic()
    with pytest.raises(ConfigError) as info:
        run_sweep(suite, out=tmp_path / "out", executor="dask", scheduler=address)
    assert time.monotonic() - start < 20
    message = str(info.value)
    assert message.startswith(f"--scheduler {address}: no Dask scheduler answered") and (
        "\n" not in message
    )
    assert not (tmp_path / "out").exists()  # refused before the folder was touched


def test_without_dask_the_error_says_how_to_install_it(tmp_path, highway_short):
    suite = write_suite(tmp_path, "nodask", tiny_table(highway_short))
    code = (
        "import sys; sys.modules['distributed'] = None; sys.modules['dask'] = None\n"
        "from spoofbench.cli import main; sys.exit(main(sys.argv[1:]))"
    )
    out = subprocess.run(
        [
            sys.executable,
            "-c",
            code,
            "sweep",
            "--suite",
            str(suite),
            "--executor",
            "dask",
            "--out",
            str(tmp_path / "out"),
        ],  # fmt: skip
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
    )
    assert out.returncode == 2
    assert out.stderr.strip() == (
        "spoofbench: error: --executor dask needs dask.distributed, which is not installed; "
        "install it with pip install 'spoofbench[dask]'"
    )
