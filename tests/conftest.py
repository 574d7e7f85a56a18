"""Shared by every test."""

import pytest


@pytest.fixture(autouse=True)
def _no_user_config(tmp_path, monkeypatch):
    # no test may read the user's config file or ANT network key, or write beside them
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    monkeypatch.delenv("PEDALCAL_ANT_NETWORK_KEY", raising=False)
