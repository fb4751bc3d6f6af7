"""Every notebook in notebooks/ runs top to bottom (nbclient) from a directory of its own (not
notebooks/: they use only installed files), with outputs stripped in git, and checks what it
shows: its cells tagged "check" assert the figures it presents, so a wrong number fails here."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("ELGAIN_NOTEBOOK_OUT", str(tmp_path))
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=300, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_every_notebook_checks_what_it_shows(path):
    nb = nbformat.read(path, as_version=4)
    checks = [c for c in nb.cells if "check" in c.metadata.get("tags", [])]
    assert checks and all("assert " in c.source for c in checks)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_outputs_are_stripped(path):
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert not cell.get("outputs") and cell.get("execution_count") is None


MUTATION = """\
# the mutation: the certificate's paper_measure returns twice its value
import elgain_opt as eo
import elgain_opt.certify.certificate as _certificate

_gains = eo.PIDGains(kp=[15, 15], ki=[15, 15], alpha0=2, alpha1=16)
_right = eo.certify(_gains, sdp=False).paper_measure
_measure = _certificate.paper_measure
_certificate.paper_measure = lambda alpha1, lam: 2 * _measure(alpha1, lam)
assert eo.certify(_gains, sdp=False).paper_measure == 2 * _right  # the mutation took effect
"""


def test_a_wrong_number_fails_the_notebook(tmp_path, monkeypatch):
    """Notebooks check what they show: with paper_measure doubled, notebook 01 fails in one of
    its check cells (an AssertionError there, not an error of the mutation itself)."""
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("ELGAIN_NOTEBOOK_OUT", str(tmp_path))
    path = next(p for p in NOTEBOOKS if p.stem == "01_paper_reproduction")
    nb = nbformat.read(path, as_version=4)
    nb.cells.insert(0, nbformat.v4.new_code_cell(MUTATION))
    client = NotebookClient(nb, timeout=300, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}})
    with pytest.raises(CellExecutionError):
        client.execute()
    failed = [c for c in nb.cells if c.cell_type == "code"
              and any(o.get("output_type") == "error" for o in c.get("outputs", []))]
    assert len(failed) == 1
    assert "check" in failed[0].metadata.get("tags", [])
    assert failed[0].outputs[-1]["ename"] == "AssertionError"
