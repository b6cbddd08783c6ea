"""The project's docs agree with its code, and every reference to them resolves.

docs/ are the authority the code points to ("see docs/attacks.md, 'Families'"), so a
table that lists what the code defines is checked against the code here: the episode
columns (docs/ARCHITECTURE.md), the truth rows, scenario keys, scenarios and sensor
profiles (docs/sensors.md) and the attack presets (docs/attacks.md). Every reference of
the form ``docs/<page>.md, 'Section'`` anywhere in the project must name an existing page
and heading, and nothing may refer to a design document outside the project.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from avgps_support import D2, D3, needs_data

from spoofbench import catalog
from spoofbench.episode import OBS_COLUMNS, OPTIONAL_OBS_COLUMNS, TRUTH_COLUMNS
from spoofbench.sensors import DEG, G0, PROFILES
from spoofbench.world import TRAJ_COLUMNS, load_scenario
from spoofbench.world.scenario import _EGO_KEYS, _TOP_KEYS

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"

#: Files whose design-document references await the change their owner makes (see
#: docs/ARCHITECTURE.md for the pages that replace them). Each must still hold one; a
#: file that no longer does must leave this list.
DESIGN_REFERENCES_PENDING: frozenset[str] = frozenset()


# --------------------------------------------------------------------------- markdown


def section(page: str, heading: str) -> str:
    """The text under ``heading`` (any level) of ``docs/page`` up to the next heading of
    the same or a higher level."""
    text = (DOCS / page).read_text()
    match = re.search(rf"^(#+) {re.escape(heading)}\s*$", text, flags=re.M)
    assert match, f"docs/{page} has no heading {heading!r}"
    level = len(match.group(1))
    rest = text[match.end() :]
    end = re.search(rf"^#{{1,{level}}} ", rest, flags=re.M)
    return rest[: end.start()] if end else rest


def table(text: str) -> list[list[str]]:
    """The body rows of the first markdown table in ``text``, cells stripped."""
    rows = []
    for line in text.splitlines():
        if line.startswith("|"):
            rows.append([c.strip() for c in line.strip().strip("|").split("|")])
        elif rows:
            break
    assert len(rows) >= 2 and set(rows[1][0]) <= set("-: "), "no markdown table found"
    return rows[2:]


def code(cell: str) -> str:
    """The name inside a cell written as `name`."""
    match = re.fullmatch(r"`([^`]+)`", cell)
    assert match, f"expected a `name` cell, got {cell!r}"
    return match.group(1)


# --------------------------------------------------------------------------- columns


@pytest.mark.parametrize(
    ("heading", "columns"),
    [
        ("Observation columns", OBS_COLUMNS),
        ("Optional observation columns", OPTIONAL_OBS_COLUMNS),
        ("Truth columns", TRUTH_COLUMNS),
    ],
)
def test_architecture_lists_the_episode_columns_with_unit_and_meaning(heading, columns):
    rows = table(section("ARCHITECTURE.md", heading))
    assert [code(r[0]) for r in rows] == list(columns)
    assert all(len(r) == 3 and r[1] and len(r[2].split()) >= 2 for r in rows), rows


def test_sensors_page_lists_the_truth_rows():
    rows = table(section("sensors.md", "Truth rows"))
    assert [code(r[0]) for r in rows] == list(TRAJ_COLUMNS)


def _doc_default(text: str, like: object) -> object:
    """A ``[default]`` as the docs write it, read as the code's value."""
    if isinstance(like, bool):
        return {"true": True, "false": False}[text]
    if isinstance(like, list):
        return [] if text == "none" else [float(v) for v in text.split(",")]
    return float(text)


def test_sensors_page_lists_every_scenario_key_and_ego_default():
    specs = section("sensors.md", "Scenario specs")
    top = table(specs)
    assert [code(r[0]) for r in top] == list(_TOP_KEYS)
    assert [r[2] == "yes" for r in top] == [required for _, _, required in _TOP_KEYS.values()]
    ego = table(specs.split("The `[ego]` table")[1])
    assert [code(r[0]) for r in ego] == list(_EGO_KEYS)
    for row, (key, (_, _, default)) in zip(ego, _EGO_KEYS.items(), strict=True):
        if default is None:
            assert row[1].endswith("(required)"), key
            continue
        shown = re.search(r"\[([^\[\]]*)\]$", row[1])
        assert shown, f"{key}: no [default] at the end of {row[1]!r}"
        assert _doc_default(shown.group(1), default) == default, key


def test_sensors_page_lists_the_scenario_catalog():
    rows = table(section("sensors.md", "Scenarios"))
    assert sorted(code(r[0]) for r in rows) == catalog.catalog_names("envs")
    for row in rows:
        sc = load_scenario(code(row[0]))
        assert code(row[1]) == sc.env_id
        assert row[2] == f"{sc.duration_s:g} s"
        assert row[3] == f"{sc.policy_hz} / {sc.gnss_hz} Hz"
        assert code(row[4]) == sc.profile


#: Units of the profile table → factor to the code's SI unit.
UNITS = {
    "m": 1.0,
    "s": 1.0,
    "m/s": 1.0,
    "m/s²": 1.0,
    "rad": 1.0,
    "–": 1.0,
    "count": 1.0,
    "1/h": 1.0,
    "°": DEG,
    "°/s": DEG,
    "°/h": DEG / 3600,
    "°/s/√Hz": DEG,
    "µg/√Hz": 1e-6 * G0,
    "%": 0.01,
}


def test_sensors_page_gives_every_profile_figure():
    rows = table(section("sensors.md", "Profiles"))
    header = (DOCS / "sensors.md").read_text().split("| figure | unit |")[1].splitlines()[0]
    names = [code(c.strip()) for c in header.strip(" |").split("|")]
    assert names == list(PROFILES)
    fields = [f for f in PROFILES["consumer"].__dataclass_fields__ if f != "name"]
    assert [code(r[0]) for r in rows] == fields
    for row in rows:
        field, factor = code(row[0]), UNITS[row[1]]
        for name, cell in zip(names, row[2:], strict=True):
            documented = float(cell) * factor
            actual = getattr(PROFILES[name], field)
            assert documented == pytest.approx(actual, rel=1e-3, abs=1e-12), (field, name)


def test_attacks_page_lists_every_preset_with_its_family_and_rate():
    rows = table(section("attacks.md", "Presets"))
    assert sorted(code(r[0]) for r in rows) == catalog.catalog_names("attacks")
    for row in rows:
        _, preset, path = catalog.resolve("attacks", code(row[0]))
        assert code(row[1]) == preset["family"], path
        assert float(row[2].split()[0]) == preset["rate"], path
        if "onset_fraction" in preset:
            onset = preset["onset_fraction"]
            low, high = onset if isinstance(onset, list) else (onset, onset)
            shown = f"{low * 100:g} %" if low == high else f"{low * 100:g}–{high * 100:g} %"
            assert row[3].startswith(shown), path
        assert (preset.get("direction", "lateral") in row[4]) or "lateral" in row[4]


# --------------------------------------------------------------------------- references

#: Where the project refers to its docs: code, tests, benchmarks, catalogs, docs, README.
SOURCES = ("spoofbench", "tests", "benchmarks", "attacks", "envs", "docs", ".ci")
REFERENCE = re.compile(r"`?docs/([A-Za-z0-9_.-]+\.md)`?(?:,\s*(['\"])([^'\"\n]+)\2)?")


def _project_files() -> list[Path]:
    files = [REPO / "README.md"]
    for folder in SOURCES:
        for path in sorted((REPO / folder).rglob("*")):
            if path.is_file() and path.suffix in (".py", ".md", ".toml", ""):
                files.append(path)
    return [f for f in files if "__pycache__" not in f.parts]


def _headings(page: Path) -> list[str]:
    return [h.replace("`", "") for h in re.findall(r"^#+ (.+?)\s*$", page.read_text(), flags=re.M)]


def _resolves(section_name: str, headings: list[str]) -> bool:
    wanted = section_name.replace("`", "")
    return any(h == wanted or h.startswith(wanted + " ") for h in headings)


def test_every_docs_reference_names_an_existing_page_and_section():
    broken = []
    for path in _project_files():
        text = path.read_text(errors="replace")
        for match in REFERENCE.finditer(text):
            page, name = DOCS / match.group(1), match.group(3)
            where = f"{path.relative_to(REPO)}:{text.count(chr(10), 0, match.start()) + 1}"
            if not page.is_file():
                broken.append(f"{where}: docs/{match.group(1)} does not exist")
            elif name and not _resolves(name, _headings(page)):
                broken.append(f"{where}: docs/{match.group(1)} has no section {name!r}")
    assert broken == []


def test_nothing_refers_to_a_design_document_outside_the_project():
    pattern = re.compile(r"DESIGN(?: ?§\s*\d+|\.md|'s)")
    found = {
        str(path.relative_to(REPO))
        for path in _project_files()
        if path.name != "test_docs.py" and pattern.search(path.read_text(errors="replace"))
    }
    assert sorted(found - DESIGN_REFERENCES_PENDING) == []
    assert sorted(DESIGN_REFERENCES_PENDING - found) == []  # fixed: take it off the list


def test_the_reference_checker_catches_a_wrong_section():
    headings = _headings(DOCS / "attacks.md")
    assert _resolves("Families", headings) and _resolves("Presets", headings)
    assert not _resolves("Famlies", headings)
    found = [m.groups() for m in REFERENCE.finditer("see `docs/attacks.md`, 'Families'.")]
    assert found == [("attacks.md", "'", "Families")]


# --------------------------------------------------------------------------- AV-GPS facts


@needs_data
def test_avgps_facts_on_dataset_3_residual_blindness():
    """The measured figures of docs/avgps-facts.md, 'Why a displacement residual is blind'."""
    from spoofbench.datasets import blind_episode, load_avgps
    from spoofbench.evidence import raw_residuals

    episode = blind_episode(load_avgps(D3))
    r, available, gnss_disp, _ = raw_residuals(episode.observations())
    attack = episode.labels == 1
    norm = np.hypot(r[:, 0], r[:, 1])
    p99 = float(np.percentile(norm[available & ~attack], 99))
    assert round(float(np.mean(gnss_disp[attack] == 0)), 2) == 0.77
    assert round(p99, 1) == 11.7
    assert round(float(np.mean(norm[attack] < p99)), 2) == 0.86
    jumps = gnss_disp[148:163]
    assert (round(float(jumps.min())), round(float(jumps.max()))) == (12, 67)
    assert (gnss_disp[163:323] == 0).all() and round(float(gnss_disp[323])) == 351


@needs_data
def test_avgps_facts_on_what_the_attacks_look_like():
    """The measured figures of docs/avgps-facts.md, 'Files and sizes' and 'What the
    attacks look like'."""
    from spoofbench.datasets import load_avgps_raw

    facts = {}
    for key, path in (("2", D2), ("3", D3)):
        raw = load_avgps_raw(path)
        attack = raw[raw["Data Type"] == 1]
        facts[key] = (
            len(raw),
            int((raw["Data Type"] == 0).sum()),
            len(attack),
            int((attack["GPS HDOP"] == 100).sum()),
            round(float((attack["Velocity (m/s)"] == 0).mean()), 2),
            round(float(attack["GPS Latitude"].min()), 2),
        )
    assert facts["2"] == (6890, 5184, 1706, 1699, 0.98, 26.14)
    assert facts["3"] == (636, 231, 405, 383, 0.91, 26.14)
