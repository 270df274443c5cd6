import os
import sys
import textwrap

import numpy as np
import pytest

import srbf  # noqa: F401  (sets DRJIT_LIBLLVM_PATH before anything imports drjit)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared")
SCENES = os.path.join(ROOT, "scenes")


_MAINS = {"srbf": "srbf.cli", "pipeline": "pipeline.cli"}


def run_module(module, *args, cwd=None, timeout=600, isolated=False, env=None):
    """``python -m module args``: a CompletedProcess-like result (``returncode``, ``stdout``,
    ``stderr``).

    The ``srbf`` and ``pipeline`` commands run in this process through their ``main(argv)``
    (what the console scripts call), with stdout and stderr captured: a subprocess would pay
    ~2-5 s of imports and compiled-kernel loading per call.  An exception that escapes
    ``main`` is what a user would see as a traceback: it comes back as exit status 1 with the
    traceback on stderr, so "one line, exit 2" assertions still fail on it.  ``isolated=True``
    (or another module, another ``cwd`` or ``env``) runs a real subprocess, for what needs one:
    signals, resource limits, environment variables read at import, a fresh interpreter."""
    import subprocess

    argv = [str(a) for a in args]
    if isolated or module not in _MAINS or (cwd is not None and os.path.abspath(cwd) != ROOT) or env is not None:
        return subprocess.run([sys.executable, "-m", module, *argv], capture_output=True, text=True, cwd=cwd or ROOT, timeout=timeout, env=env)
    return run_in_process(module, argv)


def run_in_process(module, argv):
    import contextlib
    import importlib
    import io
    import traceback

    main = importlib.import_module(_MAINS[module]).main
    out, err = io.TextIOWrapper(io.BytesIO(), encoding="utf-8", write_through=True), io.TextIOWrapper(io.BytesIO(), encoding="utf-8", write_through=True)
    old_cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = main(argv)
            except SystemExit as e:  # argparse's --help / --version
                rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
            except Exception:
                traceback.print_exc()
                rc = 1
    finally:
        os.chdir(old_cwd)
    return subprocess_result([module, *argv], rc, out, err)


def subprocess_result(args, rc, out, err):
    import subprocess

    def text(w):
        w.flush()
        return w.buffer.getvalue().decode("utf-8", "replace")

    return subprocess.CompletedProcess(args, rc, text(out), text(err))


TEST_SCENE = textwrap.dedent(
    """\
    <scene version="3.0.0">
      <integrator type="path"><integer name="max_depth" value="3"/></integrator>
      <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world"><lookat origin="0.3,-3,2.2" target="0,0,0.3" up="0,0,1"/></transform>
        <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
        <film type="hdrfilm"><integer name="width" value="40"/><integer name="height" value="30"/><rfilter type="box"/></film>
      </sensor>
      <shape type="sphere"><point name="center" value="0,0,0.5"/><float name="radius" value="0.5"/>
        <bsdf type="roughplastic"><rgb name="diffuse_reflectance" value="0.6,0.3,0.2"/><float name="alpha" value="0.2"/></bsdf></shape>
      <shape type="rectangle"><transform name="to_world"><scale value="2.5"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.5"/></bsdf></shape>
      <emitter type="constant"><rgb name="radiance" value="0.1"/></emitter>
    </scene>
    """
)


@pytest.fixture(scope="session")
def test_scene(tmp_path_factory):
    """A small scene the project has never seen: sphere on a plane, with an emitter to strip."""
    d = tmp_path_factory.mktemp("scene")
    p = d / "unseen.xml"
    p.write_text(TEST_SCENE)
    return str(p)


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory, test_scene):
    """The unseen scene rendered at 48x32, 6x8 grid, 8 spp (the issue's check)."""
    from pipeline import render_dataset

    out = tmp_path_factory.mktemp("ds") / "unseen"
    render_dataset(test_scene, out, grid="6x8", size=(48, 32), spp=8, progress=False)
    return str(out)


def shared_path(*parts):
    p = os.path.join(SHARED, *parts)
    if not os.path.exists(p):
        pytest.skip(f"{p} not present (../shared beside the checkout)")
    return p


def sphere_on_plane(W=64, H=64, n_theta=30, n_phi=40):
    """An analytic scene without Mitsuba: a sphere on a plane seen from above, Lambert +
    Blinn-Phong on the sphere, the sphere's cast shadow on the plane.

    Returns ``images (M, H, W, 3) float32, directions (M, 3), positions, normals (H, W, 3)``.
    """
    from srbf.model.sphere import grid_directions

    d, _, _ = grid_directions(n_theta, n_phi)
    ys, xs = np.mgrid[0:H, 0:W]
    u = (xs + 0.5) / W * 2.5 - 1.25
    v = (ys + 0.5) / H * 2.0 - 1.0
    r = 0.55
    rr = u**2 + v**2
    inside = rr < r * r
    z = np.sqrt(np.maximum(r * r - rr, 0))
    P = np.stack([u, v, np.where(inside, z, 0.0)], -1)
    N = np.where(inside[..., None], np.stack([u, v, z], -1) / r, np.array([0, 0, 1.0]))
    alb = np.stack([0.55 + 0.25 * np.sin(3 * u), 0.45 + 0.2 * np.cos(2 * v), 0.35 + 0.1 * u * v], -1)
    alb = np.where(inside[..., None], np.array([0.7, 0.35, 0.2]), alb)
    imgs = np.empty((len(d), H, W, 3), np.float32)
    for i, L in enumerate(d):
        h = L + np.array([0, 0, 1.0])
        h /= np.linalg.norm(h)
        spec = np.where(inside, np.maximum(N @ h, 0) ** 30 * 0.6, 0.0)
        b = P @ L
        c = np.sum(P * P, -1) - r * r
        disc = b * b - c
        shadow = (~inside) & (disc > 0) & (-b - np.sqrt(np.maximum(disc, 0)) > 0)
        imgs[i] = ((np.maximum(N @ L, 0)[..., None] * alb + spec[..., None]) * (~shadow)[..., None]).astype(np.float32)
    return imgs, d, P.astype(np.float32), N.astype(np.float32)


@pytest.fixture(scope="session")
def analytic_dataset(tmp_path_factory):
    """:func:`sphere_on_plane` at 64x64 under the paper's 30x40 grid, written as a dataset
    (with aov.exr), for examples that need the paper's light count (e.g. 0.05 bpp)."""
    from srbf import DatasetWriter

    imgs, d, P, N = sphere_on_plane()
    out = tmp_path_factory.mktemp("analytic") / "sphere"
    w = DatasetWriter(out, {"width": 64, "height": 64, "pole": [0, 0, 1], "azimuth_axis": [1, 0, 0], "irradiance": float(np.pi),
                            "sampling": "grid", "grid": {"n_theta": 30, "n_phi": 40, "hemisphere": "upper"},
                            "lights": [{"direction": x.tolist()} for x in d]})
    for i, im in enumerate(imgs):
        w.write_image(i, im)
    w.write_aov(P, N, np.ones((64, 64), np.float32))
    return str(out)


def assert_moving_a_point_light_replays(rl):
    """A second point-light position runs the kernels the first compiled (all cache hits)."""
    import drjit as dr

    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        rl.point([1, -1, 2], 3.0)
        first = [h["hash"] for h in dr.kernel_history() if h["type"] == dr.KernelType.JIT]
        rl.point([1.5, -0.5, 2.2], 2.0)
        second = [h for h in dr.kernel_history() if h["type"] == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert first and second
    assert [h["hash"] for h in second] == first and all(h["cache_hit"] for h in second)
