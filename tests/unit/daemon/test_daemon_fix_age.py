"""The daemon hands ``estimation.filter.max_fix_age_s`` to the FC output (tests/integration/fc/test_fc_fix_age.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from pbvs_companion.config import load_config
from pbvs_companion.daemon.app import Daemon

SHIPPED = Path(__file__).resolve().parents[3] / "config" / "pbvs.toml"


def test_the_tighter_of_the_two_fix_ages_limits_the_fc_output():
    config = load_config(SHIPPED)
    assert Daemon(config).fc.output.max_fix_age_ms == pytest.approx(
        min(config.fc.output.max_fix_age_ms, config.estimation.filter.max_fix_age_s * 1000.0)
    )
    strict = config.model_copy(
        update={
            "estimation": config.estimation.model_copy(
                update={"filter": config.estimation.filter.model_copy(update={"max_fix_age_s": 0.1})}
            )
        }
    )
    daemon = Daemon(strict)
    assert daemon.fc.output.max_fix_age_ms == pytest.approx(100.0)
    assert daemon.status()["fc_output_held"] == "no PBVS fix yet"
