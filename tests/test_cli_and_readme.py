"""The command line and the README's example, as a user would run them."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import gttjax
from gttjax.cli import compilation_cache_dir, main, read_face_ids

from .conftest import DATA

ROOT = Path(__file__).resolve().parents[1]


def test_demo_writes_mesh_and_report(tmp_path, capsys):
    assert main(["demo", "-o", str(tmp_path), "--resolution", "40", "--no-render"]) == 0
    V, F = gttjax.load_mesh(tmp_path / "spot_gravel.ply")
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["converged"] and report["watertight"]
    assert V.shape[0] == report["output_vertices"] and F.shape[0] == report["output_faces"]
    err = capsys.readouterr().err
    assert "Gauss-Newton 1" in err and "wrote" in err  # progress is shown


def test_transfer_command(tmp_path):
    heights = tmp_path / "h.npy"
    # Smooth bumps at 48x48: a 24x24 map is now refused as too coarse for this patch's boundary.
    from gttjax.examples import bumpy_heights

    np.save(heights, bumpy_heights(48, amplitude=1.0, seed=0))
    out, rep = tmp_path / "out.obj", tmp_path / "r.json"
    code = main(["transfer", str(DATA / "bunny.off"), "--texture", str(heights), "--patch-center",
                 "-0.03", "0.13", "0.05", "--patch-radius", "0.03", "-o", str(out), "--report", str(rep), "-q",
                 "--method", "ncc", "--scale-by", "boundary"])
    assert code == 0
    report = json.loads(rep.read_text())
    assert report["method"] == "ncc" and report["scale_by"] == "boundary"
    gttjax.load_mesh(out)


def test_bad_input_is_one_line_and_nonzero(tmp_path, capsys):
    code = main(["transfer", str(tmp_path / "missing.off"), "--texture", "x.png", "--patch-faces", "f.txt",
                 "-o", str(tmp_path / "o.ply")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("gttjax: error: mesh file not found")
    assert not (tmp_path / "o.ply").exists()


def test_patch_face_files_hold_ids_over_any_lines(tmp_path, capsys):
    # "whitespace separated": lines of any length (np.loadtxt refused lines of unequal
    # length, "the number of columns changed"), comments after #.
    ids = np.arange(40, 75)
    path = tmp_path / "faces.txt"
    path.write_text("# the patch\n" + " ".join(map(str, ids[:7])) + "\n" + "\t".join(map(str, ids[7:10]))
                    + "  # three\n\n" + "\n".join(map(str, ids[10:])) + "\n")
    np.testing.assert_array_equal(read_face_ids(path), ids)
    for text, message in (("1 2 3\n4 five\n", "value 5, 'five', is not a face id"),
                          ("1 2.5\n", "value 2, '2.5', is not a face id"), ("# none\n\n", "holds no face ids")):
        path.write_text(text)
        code = main(["transfer", str(DATA / "bunny.off"), "--texture", "x.png", "--patch-faces", str(path),
                     "-o", str(tmp_path / "o.ply")])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and message in err[0], err


def test_never_overwrites_an_input(tmp_path, capsys):
    base = tmp_path / "bunny.off"
    shutil.copy(DATA / "bunny.off", base)
    before = base.read_bytes()
    code = main(["transfer", str(base), "--texture", "x.png", "--patch-faces", "f.txt", "-o", str(base)])
    assert code == 2 and "refusing to overwrite" in capsys.readouterr().err
    assert base.read_bytes() == before


def test_non_convergence_fails_without_output(tmp_path, capsys):
    heights = tmp_path / "h.npy"
    np.save(heights, np.random.default_rng(1).random((40, 40)))
    out = tmp_path / "o.ply"
    code = main(["transfer", str(DATA / "spot.obj"), "--texture", str(heights), "--patch-center", "0.37", "-0.15",
                 "0.3", "--patch-radius", "0.3", "--height", "0.1", "--max-iterations", "1", "-o", str(out), "-q"])
    err = capsys.readouterr().err
    assert code == 3 and "did not converge" in err
    assert not out.exists() and not list(tmp_path.glob(".o.ply*"))  # no partial or temp file


@pytest.mark.parametrize("argv", [["--help"], ["demo", "--help"], ["transfer", "--help"]])
def test_help_has_examples(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "gttjax" in out and ("example" in out or "demo -o" in out)


def test_console_script_is_installed():
    exe = shutil.which("gttjax") or str(Path(sys.executable).with_name("gttjax"))
    res = subprocess.run([exe, "--help"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and "transfer" in res.stdout


def test_readme_setup_commands_and_example(tmp_path, monkeypatch):
    text = (ROOT / "README.md").read_text()
    bash = re.findall(r"```bash\n(.*?)```", text, flags=re.S)
    assert bash[0].strip() == 'pip install ".[viz]" && gttjax demo -o demo-out'
    assert bash[1].strip() == 'pip install ".[test]" && python -m pytest -q -n 2 --dist worksteal tests'
    assert 'pip install ".[test]" && python -m pytest -q -n 2 --dist worksteal tests' in (ROOT / ".ci" / "run").read_text()
    code, grad_code = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    monkeypatch.chdir(ROOT)
    code = code.replace('"bunny_bumps.ply"', repr(str(tmp_path / "bunny_bumps.ply")))
    namespace = {}
    exec(compile(code, "README.md", "exec"), namespace)
    assert namespace["result"].report["converged"]
    assert (tmp_path / "bunny_bumps.ply").is_file()
    namespace = {}
    exec(compile(grad_code, "README.md", "exec"), namespace)
    g = np.asarray(namespace["dloss_dheights"])
    assert g.shape == (32 * 32,) and np.isfinite(g).all() and np.abs(g).max() > 0


def test_readme_command_line_example_runs_verbatim(tmp_path):
    # Every line of the README's command-line block, run from the repository's root as a
    # fresh clone has it; only the output names are sent to a temporary folder.
    text = (ROOT / "README.md").read_text()
    block = re.findall(r"```bash\n(.*?)```", text, flags=re.S)[2]
    # As on a user's machine: no JAX cache folder set, so the command line keeps its own.
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["GTTJAX_COMPILATION_CACHE"] = str(tmp_path / "xla")
    exe = shutil.which("gttjax") or str(Path(sys.executable).with_name("gttjax"))
    for line in block.strip().splitlines():
        argv = line.split()
        assert argv[0] == "gttjax"
        argv = [str(tmp_path / a) if a in ("out.ply", "out.json") else a for a in argv[1:]]
        res = subprocess.run([exe, *argv, *(["-q"] if "--help" not in argv else [])], cwd=ROOT,
                             capture_output=True, text=True, timeout=300, env=env)
        assert res.returncode == 0, res.stderr
    assert (tmp_path / "out.ply").is_file() and json.loads((tmp_path / "out.json").read_text())["quality"]["ok"]
    assert any((tmp_path / "xla").iterdir()), "the command line kept no compiled program"


def test_command_line_compilation_cache_folder():
    home = os.path.join(os.path.expanduser("~"), ".cache", "gttjax", "xla")
    assert compilation_cache_dir({}) == home
    assert compilation_cache_dir({"XDG_CACHE_HOME": "/c"}) == os.path.join("/c", "gttjax", "xla")
    assert compilation_cache_dir({"GTTJAX_COMPILATION_CACHE": "/x", "XDG_CACHE_HOME": "/c"}) == "/x"
    for off in ("0", "off", "", "False"):
        assert compilation_cache_dir({"GTTJAX_COMPILATION_CACHE": off}) is None
    # JAX's own folder (JAX_COMPILATION_CACHE_DIR, or the caller's jax.config) is left alone.
    assert compilation_cache_dir({"GTTJAX_COMPILATION_CACHE": "/x"}, jax_dir="/j") is None
