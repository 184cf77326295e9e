"""Where the shipped DBC and parameter files are: the repository, else the installed copy.

A source checkout or an editable install reads ``dbc/`` and ``config/`` of the repository
(edits take effect at once). A wheel install (``pip install .``, the offline bundle) carries a
copy of both under ``cps_controller/resources/``, made by ``setup.py`` at build time, with the
same relative layout, so the relative paths inside the files (``dbc_file = "../dbc/cps.dbc"``,
a scenario's ``config = "../paper_simulation.toml"``) resolve the same way.
"""

from __future__ import annotations

from pathlib import Path

#: The repository root when this module runs from ``src/cps_controller`` (source, editable).
SOURCE_ROOT = Path(__file__).resolve().parents[2]
#: The copy inside an installed wheel.
PACKAGED_ROOT = Path(__file__).resolve().parent / "resources"


def data_root() -> Path:
    """The folder that holds ``dbc/`` and ``config/``: the repository's, else the packaged copy."""
    if (SOURCE_ROOT / "dbc" / "cps.dbc").is_file():
        return SOURCE_ROOT
    return PACKAGED_ROOT
