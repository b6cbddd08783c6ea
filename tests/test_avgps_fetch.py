"""Verified download from a loopback HTTP server and from folders; failures leave nothing."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest
from avgps_support import AVGPS_DIR, BLOB, D2, D3, flip_byte, git_blob, needs_data, serve

from spoofbench.cli import main
from spoofbench.datasets import fetch
from spoofbench.datasets.fetch import AVGPS_FILES, blob_id, fetch_avgps, resolve_base_url
from spoofbench.errors import ConfigError, DataError

pytestmark = needs_data


@pytest.fixture(autouse=True)
def _no_proxy_no_env(monkeypatch) -> None:
    """Loopback requests must not go through a proxy; no ambient mirror or data folder."""
    for name in (
        "http_proxy",
        "HTTP_PROXY",
        "https_proxy",
        "HTTPS_PROXY",
        "all_proxy",
        "ALL_PROXY",
        fetch.BASE_URL_ENV,
        fetch.DATA_ENV,
    ):
        monkeypatch.delenv(name, raising=False)


@pytest.fixture(scope="module")
def mirror() -> str:
    with serve(AVGPS_DIR) as url:
        yield url


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir()) if folder.exists() else []


def test_blob_ids_of_the_pinned_files() -> None:
    assert {k: f.blob for k, f in AVGPS_FILES.items()} == BLOB
    assert blob_id(D3) == git_blob(D3.read_bytes()) == BLOB["3"]
    assert blob_id(D2) == BLOB["2"]
    assert fetch.DEFAULT_BASE_URL == (
        "https://raw.githubusercontent.com/mehrab-abrar/"
        "AV-GPS-Dataset/81fcce2b88509b2ac22a3ac5e5143af83cb0ca87/"
    )
    assert [f.name for f in AVGPS_FILES.values()] == [
        "AV-GPS-Dataset-1.csv",
        "AV-GPS-Dataset-1-Normal-Data.csv",
        "AV-GPS-Dataset-2.csv",
        "AV-GPS-Dataset-3.csv",
    ]


def test_fetch_only_2_and_3_over_http(mirror: str, tmp_path: Path) -> None:
    lines: list[str] = []
    results = fetch_avgps(tmp_path, only=["2", "3"], base_url=mirror, echo=lines.append)
    assert [r.status for r in results] == ["downloaded", "downloaded"]
    assert (tmp_path / D2.name).read_bytes() == D2.read_bytes()
    assert (tmp_path / D3.name).read_bytes() == D3.read_bytes()
    assert _leftovers(tmp_path) == [D2.name, D3.name]
    assert len(lines) == 2 and all("downloaded and verified" in ln for ln in lines)


def test_verified_file_is_skipped(mirror: str, tmp_path: Path) -> None:
    fetch_avgps(tmp_path, only=["3"], base_url=mirror)
    before = (tmp_path / D3.name).stat()
    results = fetch_avgps(tmp_path, only=["av-gps-3"], base_url="http://127.0.0.1:9/")
    assert results[0].status == "present"  # no request made: the closed port is never hit
    after = (tmp_path / D3.name).stat()
    assert (before.st_ino, before.st_mtime_ns) == (after.st_ino, after.st_mtime_ns)


def test_missing_upstream_is_reported_and_others_still_fetched(
    mirror: str, tmp_path: Path, capsys
) -> None:
    code = main(["data", "fetch", "av-gps", "--dest", str(tmp_path), "--base-url", mirror])
    out, err = capsys.readouterr()
    assert code == 2 and "Traceback" not in err and err.count("\n") == 1
    assert "2 of 4 AV-GPS file(s) failed" in err
    assert (
        f"AV-GPS-Dataset-1.csv: FAILED: not found upstream at {mirror}AV-GPS-Dataset-1.csv"
        " (HTTP 404" in out
    )
    assert "AV-GPS-Dataset-1-Normal-Data.csv: FAILED: not found upstream" in out
    assert _leftovers(tmp_path) == [D2.name, D3.name]


def test_flipped_byte_is_rejected_and_deleted(tmp_path: Path) -> None:
    bad_mirror = tmp_path / "mirror"
    bad_mirror.mkdir()
    bad = flip_byte(D3.read_bytes(), 70_000)
    (bad_mirror / D3.name).write_bytes(bad)
    dest = tmp_path / "dest"
    with serve(bad_mirror) as url, pytest.raises(DataError) as info:
        fetch_avgps(dest, only=["3"], base_url=url)
    message = str(info.value)
    assert f"corrupted download from {url}{D3.name}" in message
    assert f"git blob id {git_blob(bad)}, expected {BLOB['3']}" in message
    assert _leftovers(dest) == []  # neither the file nor its temporary copy


def test_corrupt_local_file_is_replaced(mirror: str, tmp_path: Path) -> None:
    (tmp_path / D3.name).write_bytes(b"not the file\n")
    results = fetch_avgps(tmp_path, only=["3"], base_url=mirror)
    assert results[0].status == "downloaded" and "failed verification" in results[0].detail
    assert blob_id(tmp_path / D3.name) == BLOB["3"]


def test_corrupt_local_file_is_deleted_when_the_download_fails(tmp_path: Path) -> None:
    (tmp_path / D2.name).write_bytes(b"stale\n")
    with pytest.raises(DataError, match="not found upstream"):
        fetch_avgps(tmp_path, only=["2"], base_url=str(tmp_path / "empty-mirror"))
    assert _leftovers(tmp_path) == []


def test_partial_download_is_deleted(tmp_path: Path) -> None:
    with serve(AVGPS_DIR, half=True) as url, pytest.raises(DataError) as info:
        fetch_avgps(tmp_path / "dest", only=["3"], base_url=url, timeout=10)
    assert "broke off" in str(info.value) or "partial download" in str(info.value)
    assert _leftovers(tmp_path / "dest") == []


def test_offline_says_what_to_download_and_where(tmp_path: Path, capsys) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again when the block ends: nothing listens
    url = f"http://127.0.0.1:{port}/"
    assert (
        main(
            ["data", "fetch", "av-gps", "--only", "2,3", "--dest", str(tmp_path), "--base-url", url]
        )
        == 2
    )
    out, err = capsys.readouterr()
    assert "Traceback" not in err and err.count("\n") == 1
    assert f"cannot reach {url}" in err
    assert (
        f"download {url}AV-GPS-Dataset-2.csv, {url}AV-GPS-Dataset-3.csv by hand into "
        f"{tmp_path}" in err
    )
    assert _leftovers(tmp_path) == []


def test_folder_and_file_url_mirrors(tmp_path: Path) -> None:
    assert resolve_base_url(str(AVGPS_DIR)) == AVGPS_DIR.resolve().as_uri() + "/"
    fetch_avgps(tmp_path / "a", only=["3"], base_url=str(AVGPS_DIR))
    fetch_avgps(tmp_path / "b", only=["3"], base_url=AVGPS_DIR.resolve().as_uri())
    for sub in ("a", "b"):
        assert blob_id(tmp_path / sub / D3.name) == BLOB["3"]


def test_environment_mirror_and_data_folder(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.setenv(fetch.BASE_URL_ENV, str(AVGPS_DIR))
    monkeypatch.setenv(fetch.DATA_ENV, str(tmp_path / "env-data"))
    assert main(["data", "fetch", "av-gps", "--only", "3"]) == 0
    assert (tmp_path / "env-data" / "av-gps" / D3.name).is_file()
    assert (
        main(["data", "fetch", "av-gps", "--only", "3", "--data-dir", str(tmp_path / "arg-data")])
        == 0
    )
    assert (tmp_path / "arg-data" / "av-gps" / D3.name).is_file()
    out = capsys.readouterr().out
    assert out.count("downloaded and verified") == 2


def test_bad_only_keys(tmp_path: Path, capsys) -> None:
    assert main(["data", "fetch", "av-gps", "--only", "2,9", "--dest", str(tmp_path)]) == 2
    assert "unknown AV-GPS dataset '9'" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="--only"):
        fetch_avgps(tmp_path, only=[])


def test_a_folder_at_a_data_file_path_fails_that_file_only(mirror: str, tmp_path: Path) -> None:
    blocked = tmp_path / AVGPS_FILES["3"].name
    (blocked / "mine").mkdir(parents=True)  # a user's folder, with something in it
    lines: list[str] = []
    with pytest.raises(DataError, match=r"1 of 2 AV-GPS file\(s\) failed") as info:
        fetch_avgps(tmp_path, only=["2", "3"], base_url=mirror, echo=lines.append)
    assert f"{blocked} is a folder where the file goes; remove it" in str(info.value)
    assert "\n" not in str(info.value)
    assert blob_id(tmp_path / AVGPS_FILES["2"].name) == BLOB["2"]  # the other file arrived
    assert (blocked / "mine").is_dir()  # nothing deleted
    assert lines[1].startswith(f"{AVGPS_FILES['3'].name}: FAILED: {blocked} is a folder")
    # loading it names the folder too, not 'not downloaded'
    from spoofbench.datasets.avgps import resolve_dataset

    with pytest.raises(DataError, match=r"is a folder, not an AV-GPS CSV; give the CSV file"):
        resolve_dataset(blocked)
