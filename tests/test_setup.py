import os
import subprocess
import sys

from .conftest import ROOT


def test_llvm_found_and_new_enough():
    from srbf._env import _llvm_version, find_libllvm

    p = find_libllvm()
    assert p is not None and _llvm_version(p) >= 17
    assert _llvm_version(os.environ["DRJIT_LIBLLVM_PATH"]) >= 17


def test_user_override_wins(tmp_path):
    fake = tmp_path / "libLLVM-99.so"
    fake.write_bytes(b"")
    code = "import os, srbf; print(os.environ['DRJIT_LIBLLVM_PATH'])"
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, "DRJIT_LIBLLVM_PATH": str(fake)}, capture_output=True, text=True)
    assert out.stdout.strip() == str(fake)


def test_meshes_are_what_the_generator_writes(tmp_path):
    from pipeline.meshes import build_all

    for p in build_all(tmp_path):
        name = os.path.basename(p)
        committed = os.path.join(ROOT, "scenes", "meshes", name)
        assert open(p, "rb").read() == open(committed, "rb").read(), f"{name}: run python -m pipeline.meshes"


def test_bundled_scenes_render_small(tmp_path):
    from pipeline import render_dataset
    from srbf import read_dataset

    for name, size in (("attic", (64, 16)), ("ding", (32, 32)), ("forbid", (64, 16)), ("glossy_ding", (32, 32))):
        render_dataset(os.path.join(ROOT, "scenes", f"{name}.xml"), tmp_path / name, grid="1x2", size=size, spp=2, progress=False)
        ds = read_dataset(tmp_path / name)
        imgs = ds.load_images()
        assert imgs.shape == (2, size[1], size[0], 3) and imgs.mean() > 0.01, name
        assert ds.manifest["pole"] == [0.0, 0.0, 1.0]
