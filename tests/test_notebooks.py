"""The notebooks run as written (at a small size), so their claims stay true."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


@pytest.mark.parametrize("name", ["inverse_design.ipynb"])
def test_notebook_runs(name, tmp_path, monkeypatch):
    monkeypatch.setenv("GTTJAX_NOTEBOOK_SIZE", "16")
    monkeypatch.setenv("GTTJAX_NOTEBOOK_FIGURE", str(tmp_path / "figure.png"))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = json.loads((NOTEBOOKS / name).read_text())
    namespace = {"__name__": "__notebook__"}
    for i, cell in enumerate(nb["cells"]):
        if cell["cell_type"] == "code":
            exec(compile("".join(cell["source"]), f"{name}[{i}]", "exec"), namespace)
    assert (tmp_path / "figure.png").stat().st_size > 1000
