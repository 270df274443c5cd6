"""The public API and the layout: what the docs show runs as written, the core works without
the extras, no import cycles, keywords that do not exist are errors, the CLI takes what a
person types."""
import ast
import os
import re
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import srbf
from srbf import Basis, SHBasis, SRBFBasis

from .conftest import ROOT, run_module

PACKAGES = ("srbf", "pipeline")


def _modules():
    """``{module name: path}`` of every module of the project's packages."""
    out = {}
    for pkg in PACKAGES:
        for dp, _, fs in os.walk(os.path.join(ROOT, pkg)):
            for f in fs:
                if f.endswith(".py"):
                    rel = os.path.relpath(os.path.join(dp, f), ROOT)[:-3].replace(os.sep, ".")
                    out[rel[: -len(".__init__")] if rel.endswith(".__init__") else rel] = os.path.join(dp, f)
    return out


def _resolve(mod, node, is_pkg):
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = mod if is_pkg else mod.rsplit(".", 1)[0]
    for _ in range(node.level - 1):
        base = base.rsplit(".", 1)[0]
    target = (base + "." + node.module if node.module else base) if node.level else node.module
    # `from . import x` may name a submodule
    return [target] + [f"{target}.{a.name}" for a in node.names]


def test_no_import_cycles_and_no_function_level_project_imports():
    mods = _modules()
    graph = {m: set() for m in mods}
    late = []
    for m, path in mods.items():
        tree = ast.parse(open(path).read())
        is_pkg = path.endswith("__init__.py")
        in_functions = {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef)) for n in ast.walk(f)}
        own = {".".join(m.split(".")[:i]) for i in range(1, m.count(".") + 1)}  # packages being imported already
        for node in ast.walk(tree):
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            targets = [t for t in _resolve(m, node, is_pkg) if t in mods]
            if not targets:
                continue
            if id(node) in in_functions:
                late.append(f"{m}:{node.lineno}")
                continue
            for t in targets:  # importing a.b.c runs a/__init__ and a/b/__init__ first
                parts = t.split(".")
                graph[m].update(x for x in (".".join(parts[:i]) for i in range(1, len(parts) + 1)) if x in mods and x != m and x not in own)
    assert not late, f"function-level imports of project modules: {late}"
    assert "srbf.codec" in graph["srbf.relight.kernels"] and "srbf.codec.api" in graph["srbf.codec"] and "srbf.model.fitting" in graph["srbf.codec.api"]  # the graph is real
    state, stack = {}, []

    def visit(u):
        state[u] = 1
        stack.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(v):] + [v]))
            if v not in state:
                visit(v)
        stack.pop()
        state[u] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_no_module_above_500_lines():
    long = {m: n for m, p in _modules().items() if (n := sum(1 for _ in open(p))) > 500}
    assert not long, long


BLOCKED = ("av", "matplotlib", "mitsuba", "dask", "distributed", "PIL", "tqdm", "psutil", "imageio", "imagecodecs", "pywt",
           "constriction")


def test_core_works_without_the_extras(small_dataset, tmp_path):
    """fit, encode, decode, relight and the core CLI with PyAV, matplotlib, Mitsuba, Dask,
    Pillow, tqdm, psutil, imageio and PyWavelets impossible to import."""
    code = textwrap.dedent(f"""
        import importlib.abc, sys
        BLOCKED = {BLOCKED!r}
        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in BLOCKED:
                    raise ImportError("blocked extra: " + name)
        sys.meta_path.insert(0, Block())
        import numpy as np
        import srbf
        from srbf.cli import main
        ds = srbf.read_dataset({small_dataset!r})
        r = srbf.encode(ds, {str(tmp_path / "c.srbf")!r}, k=9, bpp=0.5)
        dec = srbf.decode(r.path)
        img = srbf.relight_point(dec, positions=ds.positions(), position=[0.5, -1.0, 2.0], intensity=5.0)
        assert img.shape == (ds.height, ds.width, 3) and np.isfinite(img).all() and img.max() > 0
        print("psnr", srbf.evaluate_file(r.path, ds)["psnr_db"])
        for argv in (["relight", r.path, "--direction", "-0.3,0.2,0.9", "-o", {str(tmp_path / "x.png")!r}],
                     ["encode", {small_dataset!r}, "-o", {str(tmp_path / "raw.srbf")!r}, "--k", "9", "--raw"],
                     ["eval", r.path, {small_dataset!r}, "--json"], ["info", r.path]):
            assert main(argv) == 0, argv
        loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
        assert not loaded, loaded
        print("core ok")
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert p.returncode == 0 and "core ok" in p.stdout, p.stderr[-3000:]
    png = (tmp_path / "x.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    # without the extras, the same file and the same score as with them
    ds = srbf.read_dataset(small_dataset)
    srbf.encode(ds, tmp_path / "full.srbf", k=9, bpp=0.5)
    assert (tmp_path / "full.srbf").read_bytes() == (tmp_path / "c.srbf").read_bytes()
    psnr = float(next(x for x in p.stdout.splitlines() if x.startswith("psnr ")).split()[1])
    assert psnr == srbf.evaluate_file(tmp_path / "full.srbf", ds)["psnr_db"]


def _example(text):
    """The first indented ``::`` block (docstrings) or python fence (README) of ``text``."""
    m = re.search(r"```python\n(.*?)```", text, re.S)
    if m:
        return m.group(1)
    m = re.search(r"::\n\n((?:    .*\n|\n)+)", text)
    return textwrap.dedent(m.group(1))


@pytest.mark.parametrize("where", ["package docstring", "README"])
def test_documented_examples_run_as_written(where, analytic_dataset, tmp_path, monkeypatch):
    """The examples use data/ding: here a 64x64 analytic dataset with the same 30x40 lights stands in for it."""
    src = srbf.__doc__ if where == "package docstring" else open(os.path.join(ROOT, "README.md")).read()
    code = _example(src)
    assert "srbf." in code
    (tmp_path / "data").mkdir()
    os.symlink(analytic_dataset, tmp_path / "data" / "ding")
    monkeypatch.chdir(tmp_path)
    ns = {}
    exec(compile(code, f"<{where} example>", "exec"), ns)
    assert os.path.getsize(tmp_path / "ding.srbf") > 0


def test_names_and_types_the_docs_promise():
    for name in srbf.__all__:
        assert hasattr(srbf, name), name
    assert callable(srbf.fit) and callable(srbf.relight_point)  # srbf.fit is the function; the module is srbf.model.fitting
    b = SRBFBasis.hammersley(9)
    assert isinstance(b, Basis) and isinstance(SHBasis(2), Basis)
    assert SRBFBasis.kind == "srbf" and SHBasis.kind == "sh"
    with pytest.raises(TypeError):
        SRBFBasis(b.centres, b.spread, kind="sh")  # the kind is the class's, not a field


def test_unknown_keywords_raise_instead_of_vanishing(tmp_path):
    rng = np.random.default_rng(0)
    maps = rng.normal(size=(9, 6, 8, 3)).astype(np.float32) * 0.1
    b = SRBFBasis.hammersley(9)
    L = np.array([0.3, 0.2, 0.9]) / np.linalg.norm([0.3, 0.2, 0.9])
    exact = srbf.relight_directional(maps, b, L, mode="exact")
    np.testing.assert_allclose(exact, srbf.relight_reference(maps, b, direction=L), rtol=1e-5, atol=1e-6)
    with pytest.raises(TypeError):
        srbf.relight_directional(maps, b, L, bogus=1)
    srbf.encode_maps(maps, b, srbf.hammersley(40)[0], tmp_path / "m.srbf", raw=True)
    with pytest.raises(TypeError):
        srbf.decode(tmp_path / "m.srbf", maps=[1])  # the keyword is indices=
    dec = srbf.decode(tmp_path / "m.srbf", indices=[1, 3])
    np.testing.assert_array_equal(dec.maps, maps[[1, 3]])
    with pytest.raises(TypeError, match="from_decoded"):
        srbf.Relighter(srbf.decode(tmp_path / "m.srbf"))
    with pytest.raises(srbf.SrbfError, match="all k maps"):
        srbf.Relighter.from_decoded(dec)


def test_encode_returns_a_typed_result(small_dataset, tmp_path):
    ds = srbf.read_dataset(small_dataset)
    r = srbf.encode(ds, tmp_path / "t.srbf", k=9, raw=True)
    assert isinstance(r, srbf.EncodeResult) and isinstance(r.fit_result, srbf.FitResult)
    d = r.to_dict()
    assert "fit_result" not in d and d["file_bytes"] == os.path.getsize(tmp_path / "t.srbf") and d["fit"] == "constrained"
    assert d["bpp"] == srbf.bits_per_pixel(d["file_bytes"], ds.n_lights, ds.width, ds.height)


def test_a_missing_backend_is_a_backend_error():
    try:
        import drjit as dr

        if dr.has_backend(dr.JitBackend.CUDA):
            pytest.skip("this machine has CUDA")
    except ImportError:
        pass
    maps = np.zeros((9, 4, 4, 3), np.float32)
    with pytest.raises(srbf.BackendError) as e:
        srbf.Relighter(maps, SRBFBasis.hammersley(9), backend="cuda")
    assert not isinstance(e.value, srbf.SrbfError)  # an environment fault, not bad input


def test_cli_takes_a_leading_minus_and_normalizes_directions(small_dataset, tmp_path):
    ds = srbf.read_dataset(small_dataset)
    f = tmp_path / "r.srbf"
    srbf.encode(ds, f, k=9, raw=True)
    a, b, c = tmp_path / "a.exr", tmp_path / "b.exr", tmp_path / "c.exr"
    r = run_module("srbf", "relight", f, "--direction", "-0.45,0.35,0.82", "-o", a)
    assert r.returncode == 0, r.stderr
    r = run_module("srbf", "relight", f, "--direction=-0.45,0.35,0.82", "-o", b)
    assert r.returncode == 0, r.stderr
    np.testing.assert_array_equal(srbf.read_rgb(a), srbf.read_rgb(b))
    # not unit length: normalized, with a note; the image is that of the unit vector
    r = run_module("srbf", "relight", f, "--direction", "0.30,0.20,0.93", "-o", c)
    assert r.returncode == 0 and "normalized" in r.stderr, r.stderr
    L = np.array([0.30, 0.20, 0.93])
    np.testing.assert_allclose(srbf.read_rgb(c), srbf.relight_reference(srbf.decode(f).maps, srbf.decode(f).basis, direction=L / np.linalg.norm(L)),
                               rtol=1e-4, atol=1e-5)
    for bad, needle in (("0,0,0", "zero vector"), ("1,2", "X,Y,Z"), ("nan,0,1", "finite")):
        r = run_module("srbf", "relight", f, "--direction", bad, "-o", c)
        assert r.returncode == 2 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    r = run_module("srbf", "relight", f, "--point", "-0.5,-1,2", "--positions", small_dataset, "-o", c)
    assert r.returncode == 0, r.stderr


def test_one_wh_parser():
    from srbf._checks import parse_wh

    assert parse_wh("64x48") == parse_wh("64X48") == parse_wh("64×48") == parse_wh(" 64 x 48 ") == (64, 48)
    for bad in ("64", "0x4", "-1x4", "4x", "axb"):
        with pytest.raises(srbf.SrbfError, match="--size"):
            parse_wh(bad)


def test_every_public_function_documents_its_parameters():
    """The public surface is documented as numpydoc promises: every class and function in
    ``srbf.__all__`` has a docstring, and every named parameter of a function appears in it
    (a renamed or added parameter the docs forgot fails here)."""
    import inspect

    missing = []
    for name in srbf.__all__:
        obj = getattr(srbf, name)
        if not (inspect.isfunction(obj) or inspect.isclass(obj)):
            continue
        doc = inspect.getdoc(obj) or ""
        if not doc:
            missing.append(f"{name}: no docstring")
            continue
        if inspect.isfunction(obj):
            for p in inspect.signature(obj).parameters.values():
                if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD) and not re.search(rf"\b{re.escape(p.name)}\b", doc):
                    missing.append(f"{name}({p.name})")
    assert not missing, f"undocumented: {missing}"


def test_docstrings_cite_documents_in_the_repository():
    """The code cites its design as ``docs/design.md §N``: the document is in the
    repository, every section cited exists, and nothing cites a file outside it."""
    design = open(os.path.join(ROOT, "docs", "design.md")).read()
    sections = set(re.findall(r"^## (\d+)\. ", design, re.M))
    cited, outside = set(), []
    for path in _modules().values():
        text = open(path).read()
        cited.update(re.findall(r"docs/design\.md §(\d+)", text))
        if re.search(r"DESIGN(\.md)? §|\.\./shared/(DESIGN|paper)", text):
            outside.append(os.path.relpath(path, ROOT))
    assert cited and cited <= sections, (cited, sections)
    assert not outside, f"cite a document outside the repository: {outside}"


def test_old_keyword_names_still_work_with_a_warning(small_dataset, tmp_path):
    """The vocabulary of docs/api.md: ``method``, ``split``, ``directions``, ``position``.
    The old names give the same result with a DeprecationWarning; both at once is an error."""
    ds = srbf.read_dataset(small_dataset)
    fitted = srbf.fit(ds, basis="ptm", method="ridge")
    new = srbf.encode(ds, tmp_path / "new.srbf", fitted=fitted, bpp=1.0, allocation="equal", split=(1, 1, 1))
    with pytest.warns(DeprecationWarning, match="fit_method"), pytest.warns(DeprecationWarning, match="yuv_split"):
        old = srbf.encode(ds, tmp_path / "old.srbf", fitted=fitted, bpp=1.0, allocation="equal", fit_method="ridge", yuv_split=(1, 1, 1))
    assert (tmp_path / "new.srbf").read_bytes() == (tmp_path / "old.srbf").read_bytes() and new.k == old.k == 6
    with pytest.raises(TypeError, match="both method= and"):
        srbf.encode(ds, tmp_path / "x.srbf", basis="ptm", method="ridge", fit_method="ridge", raw=True)
    srbf.encode_maps(fitted.maps, fitted.basis, ds.directions, tmp_path / "m1.srbf", raw=True)
    with pytest.warns(DeprecationWarning, match="lights"):
        srbf.encode_maps(fitted.maps, fitted.basis, lights=ds.directions, path=tmp_path / "m2.srbf", raw=True)
    assert (tmp_path / "m1.srbf").read_bytes() == (tmp_path / "m2.srbf").read_bytes()
    P = ds.positions()
    a = srbf.relight_reference(fitted.maps, fitted.basis, P, position=[0.3, -1.0, 2.0], intensity=5.0)
    with pytest.warns(DeprecationWarning, match="point"):
        b = srbf.relight_reference(fitted.maps, fitted.basis, P, point=[0.3, -1.0, 2.0], intensity=5.0)
    np.testing.assert_array_equal(a, b)
    assert "lights" not in inspect_params(srbf.encode_maps)[:4] and "fit_method" not in inspect_params(srbf.encode)[:6]


def inspect_params(f):
    import inspect

    return list(inspect.signature(f).parameters)


def test_library_errors_name_parameters_and_the_cli_names_flags(small_dataset, tmp_path):
    """A library error speaks of the API's parameter (``bpp``, ``hold_out``); the command
    line turns it into its flag (``--bpp``, ``--hold-out``)."""
    ds = srbf.read_dataset(small_dataset)
    with pytest.raises(srbf.SrbfError, match=r"^bpp must be in \(0, 64\]") as e:
        srbf.encode(ds, tmp_path / "x.srbf", bpp=100.0)
    assert e.value.param == "bpp" and "--" not in str(e.value)
    with pytest.raises(srbf.SrbfError, match="^hold_out must be") as e:
        ds.held_out_split(1)
    assert e.value.param == "hold_out"
    r = run_module("srbf", "encode", small_dataset, "-o", tmp_path / "x.srbf", "--bpp", "100")
    assert r.returncode == 2 and "error: --bpp must be in (0, 64]" in r.stderr, r.stderr
    r = run_module("srbf", "encode", small_dataset, "-o", tmp_path / "x.srbf", "--hold-out", "100000")
    assert r.returncode == 2 and "error: --hold-out must be" in r.stderr, r.stderr
    assert not (tmp_path / "x.srbf").exists()


def test_the_tests_the_readme_names_exist():
    """The README's bad-input table names the test holding each class: each must exist."""
    readme = open(os.path.join(ROOT, "README.md")).read()
    named = set(re.findall(r"`(test_\w+)`", readme))
    assert len(named) >= 10
    sources = "".join(open(os.path.join(ROOT, "tests", f)).read()
                      for f in os.listdir(os.path.join(ROOT, "tests")) if f.endswith(".py"))
    defined = set(re.findall(r"^def (test_\w+)", sources, re.M))
    assert named <= defined, sorted(named - defined)
