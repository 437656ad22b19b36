"""docs/interface.md is the contract, kept equal to the shared original where it exists."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT.parent / "shared" / "interface.md"


def test_docs_interface_is_the_shared_contract_verbatim():
    if not SHARED.is_file():
        pytest.skip("no shared contract beside the repository")
    assert (ROOT / "docs" / "interface.md").read_text() == SHARED.read_text(), (
        "docs/interface.md differs from the contract: behaviour beyond it belongs in docs/guide/")
