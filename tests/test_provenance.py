"""What a result records about the code that produced it."""

from __future__ import annotations

import re

from spoofbench import provenance


def test_code_fingerprint_is_stable_and_covers_the_catalogs(tmp_path, monkeypatch) -> None:
    digest = provenance.code_fingerprint()
    assert re.fullmatch(r"[0-9a-f]{16}", digest)
    assert provenance.code_fingerprint.__wrapped__() == digest  # not just cached
    (tmp_path / "extra.toml").write_text('family = "ramp"\n')
    monkeypatch.setattr(provenance, "catalog_dir", lambda kind: tmp_path)
    assert provenance.code_fingerprint.__wrapped__() != digest
