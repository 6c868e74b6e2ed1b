"""Editing the shipped config as the docs tell a user: inside the named section only."""

from __future__ import annotations

from pathlib import Path

import pytest

from pbvs_companion.sim.user_config import replace_in_section

SHIPPED = (Path(__file__).resolve().parents[3] / "config/pbvs.toml").read_text()


def test_the_line_is_replaced_in_its_own_section_not_the_first_like_it() -> None:
    text = "[a]\nenabled = false\n\n[b.c]\n# why\nenabled = false\nport = 1\n"
    assert replace_in_section(text, "b.c", "enabled = false", "enabled = true") == (
        "[a]\nenabled = false\n\n[b.c]\n# why\nenabled = true\nport = 1\n"
    )


def test_a_missing_section_or_line_is_an_error_naming_it() -> None:
    with pytest.raises(ValueError, match=r"no \[x\] section"):
        replace_in_section("[a]\nk = 1\n", "x", "k = 1", "k = 2")
    with pytest.raises(ValueError, match=r"\[a\] has no 'k = 3'"):
        replace_in_section("[a]\nk = 1\n[b]\nk = 3\n", "a", "k = 3", "k = 4")


def test_the_shipped_files_switches_that_tests_turn_on_are_where_they_say() -> None:
    for section in ("ui.video", "fc.landing_target"):
        edited = replace_in_section(SHIPPED, section, "enabled = false", "enabled = true")
        assert edited.count("enabled = true") == SHIPPED.count("enabled = true") + 1
