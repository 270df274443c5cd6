import os
import sys
import textwrap

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared")
SCENES = os.path.join(ROOT, "scenes")

import srbf  # noqa: E402  (sets DRJIT_LIBLLVM_PATH)


def run_module(module, *args, cwd=None, timeout=600):
    """Run ``python -m module args`` and return the CompletedProcess."""
    import subprocess

    return subprocess.run([sys.executable, "-m", module, *map(str, args)], capture_output=True, text=True, cwd=cwd or ROOT, timeout=timeout)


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
