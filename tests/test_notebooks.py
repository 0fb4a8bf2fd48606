"""Execute every notebook in notebooks/ with small parameters; no cell may raise.

A cell with small parameters is injected after the cell tagged "parameters" (papermill's
convention): the source text in the notebook's ``metadata["jaxsph"]["test_parameters"]`` when it
has one (each scene has its own units and knobs), else ``dx = 0.05`` and ``T_end = 0.5``. The
notebook runs in a temporary working folder so its output files land there. The kernel is
"python3": jupyter_client starts it with this interpreter (sys.executable) when the kernelspec's
command is plain ``python``, so the kernel sees the same environment (jaxsph installed) as pytest.
"""
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
OVERRIDES = "dx = 0.05\nT_end = 0.5\n"
CELL_TIMEOUT_S = 600


def inject_parameters(nb, source: str = OVERRIDES):
    """Insert a code cell with ``source`` after the cell tagged "parameters"; returns nb."""
    tagged = [i for i, cell in enumerate(nb.cells) if "parameters" in cell.get("metadata", {}).get("tags", [])]
    assert tagged, "notebook has no cell tagged 'parameters'"
    cell = nbformat.v4.new_code_cell(source, metadata={"tags": ["injected-parameters"]})
    nb.cells.insert(tagged[0] + 1, cell)
    return nb


def parameters_for(nb) -> str:
    """Source of the injected cell: the notebook's metadata["jaxsph"]["test_parameters"], else OVERRIDES."""
    return nb.metadata.get("jaxsph", {}).get("test_parameters", OVERRIDES)


def test_notebooks_found():
    assert NOTEBOOKS, "no notebooks in notebooks/"


# quickstart runs in CI; the sedimentation, abrasive-impact and water-jet (awj_impact) notebooks (65 s,
# 56 s and 53–62 s on the 2-core CI machine, their compiles) are `-m slow` to keep the suite inside
# CI's limit.
FAST_NOTEBOOKS = {"quickstart"}


@pytest.mark.parametrize("path", [p if p.stem in FAST_NOTEBOOKS else pytest.param(p, marks=pytest.mark.slow)
                                  for p in NOTEBOOKS], ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    nb = nbformat.read(path, as_version=4)
    nb = inject_parameters(nb, parameters_for(nb))
    nb.cells.append(nbformat.v4.new_code_cell("import sys; print(sys.prefix)"))
    nbformat.validate(nb)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT_S, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError naming the failing cell
    errors = [out for cell in nb.cells if cell.cell_type == "code" for out in cell.get("outputs", [])
              if out.get("output_type") == "error"]
    assert not errors, errors
    # The kernel ran in this environment, and the notebook wrote its outputs into the working folder.
    assert nb.cells[-1].outputs[0]["text"].strip() == sys.prefix
    assert list(tmp_path.glob("*.h5")), f"no HDF5 output in {tmp_path}"
