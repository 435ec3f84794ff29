"""The notebooks run as written (at a small size), so their claims stay true."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


# Each notebook at a small size (its own default is the full-size run).
SIZES = {"descriptors.ipynb": "24", "inverse_design.ipynb": "16", "jacobians.ipynb": "24", "paper_examples.ipynb": "24",
         "quickstart.ipynb": "48"}


@pytest.mark.parametrize("name", sorted(SIZES))
def test_notebook_runs(name, tmp_path, monkeypatch):
    monkeypatch.setenv("GTTJAX_NOTEBOOK_SIZE", SIZES[name])
    monkeypatch.setenv("GTTJAX_NOTEBOOK_FIGURE", str(tmp_path / "figure.png"))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = json.loads((NOTEBOOKS / name).read_text())
    namespace = {"__name__": "__notebook__"}
    for i, cell in enumerate(nb["cells"]):
        if cell["cell_type"] == "code":
            exec(compile("".join(cell["source"]), f"{name}[{i}]", "exec"), namespace)
    assert (tmp_path / "figure.png").stat().st_size > 1000
