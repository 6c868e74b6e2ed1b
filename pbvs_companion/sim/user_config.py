"""The shipped config/pbvs.toml edited as the docs tell a user: for the tests and tools that run
the daemon on it (docs/simulator.md)."""

from __future__ import annotations


def replace_in_section(text: str, section: str, old: str, new: str) -> str:
    """``text`` (a TOML file) with the first ``old`` inside ``[section]`` replaced by ``new``.

    ValueError naming what is missing where the file no longer has the section or the line:
    an edit that lands in another section (``enabled = false`` is in several) is worse than none.
    """
    header = f"[{section}]\n"
    start = text.find(header)
    if start < 0:
        raise ValueError(f"no [{section}] section")
    end = text.find("\n[", start + len(header))
    end = len(text) if end < 0 else end
    at = text.find(old, start, end)
    if at < 0:
        raise ValueError(f"[{section}] has no {old!r}")
    return text[:at] + new + text[at + len(old) :]
