"""Loading a user's Mitsuba scene once and rendering it under one changing light.

The scene XML is parsed with ElementTree: every ``<emitter>`` (top-level or an area
light inside a shape) is removed with a warning, the film size is overridden when
asked, and one emitter of our own (id ``srbf_light``) is added.  For directional
lights only that emitter's ``to_world`` changes between images, through
``mi.traverse`` — the scene is never reloaded and the render kernel is reused.
"""
from __future__ import annotations

import hashlib
import logging
import math
import os
import xml.etree.ElementTree as ET

import numpy as np

from srbf._env import load_mitsuba
from srbf._errors import SrbfError

log = logging.getLogger("pipeline")

__all__ = ["SceneSpec", "LoadedScene", "scene_defaults"]

LIGHT_ID = "srbf_light"


def _fmt(v) -> str:
    return ",".join(repr(float(x)) for x in v)


def _parse(path: str) -> ET.ElementTree:
    if not os.path.isfile(path):
        raise SrbfError(f"{path}: scene file does not exist")
    try:
        tree = ET.parse(path)
    except ET.ParseError as e:
        raise SrbfError(f"{path}: not a parsable scene XML ({e})") from None
    if tree.getroot().tag != "scene":
        raise SrbfError(f"{path}: root element is <{tree.getroot().tag}>, expected <scene>")
    return tree


def _inline(root: ET.Element, base: str, dirs: list, depth: int = 0) -> ET.Element:
    """Replace every ``<include filename=…/>`` by the included scene's children.

    A ``<default>`` of an included file is dropped when the including file already
    defines that name (the outer default wins, as in Mitsuba).
    """
    if depth > 16:
        raise SrbfError(f"{base}: scene includes nest too deeply")
    defined = {d.get("name") for d in root.findall("default")}
    out = ET.Element(root.tag, root.attrib)
    for child in root:
        if child.tag == "include" and child.get("filename"):
            inc = os.path.join(base, child.get("filename"))
            if not os.path.isfile(inc):
                raise SrbfError(f"{inc}: included scene file does not exist")
            sub = _inline(_parse(inc).getroot(), os.path.dirname(inc), dirs, depth + 1)
            if os.path.dirname(inc) not in dirs:
                dirs.append(os.path.dirname(inc))
            for g in sub:
                if g.tag == "default" and g.get("name") in defined:
                    continue
                out.append(g)
        else:
            out.append(child)
    return out


def _expanded(path: str):
    dirs = [os.path.dirname(os.path.abspath(path))]
    root = _inline(_parse(path).getroot(), dirs[0], dirs)
    return root, dirs


def scene_defaults(path: str) -> dict:
    """The ``<default>`` values of a scene file and its includes (``name → value`` strings)."""
    root, _ = _expanded(path)
    return {d.get("name"): d.get("value") for d in root.findall("default")}


class SceneSpec:
    """What determines a render: scene file, size, spp, seed, variant.

    Picklable, so it can be sent to worker processes and Dask workers.
    """

    def __init__(self, path, size=None, spp=None, seed=0, variant=None, defines=None):
        self.path = os.path.abspath(os.fspath(path))
        self.defines = {str(k): str(v) for k, v in (defines or {}).items()}
        self.size = tuple(int(x) for x in size) if size else None
        self.spp = int(spp) if spp else None
        self.seed = int(seed)
        self.variant = variant
        root, self.search_dirs = self._root()  # validates early
        self.sha256 = hashlib.sha256(ET.tostring(root)).hexdigest()
        self.n_emitters_removed = sum(1 for _ in root.iter("emitter"))

    def _root(self):
        root, dirs = _expanded(self.path)
        have = {d.get("name"): d for d in root.findall("default")}
        for k, v in self.defines.items():
            if k not in have:
                raise SrbfError(f"-D {k}={v}: {self.path} declares no <default name=\"{k}\">")
            have[k].set("value", v)
        return root, dirs

    def key(self):
        return (self.path, self.sha256, self.size, self.spp, self.seed, self.variant)

    def xml(self, emitter_xml: str | None, hide_emitters: bool = False) -> str:
        """Scene text with its emitters stripped, the size override, and ``emitter_xml`` added.
        ``hide_emitters``: the integrator does not show directly visible emitters (an
        environment map behind the scene, an area light in view): relit images have no
        such pixels either."""
        root, _ = self._root()
        if hide_emitters:
            for integ in root.findall("integrator"):
                for e in list(integ):
                    if e.get("name") == "hide_emitters":
                        integ.remove(e)
                ET.SubElement(integ, "boolean", {"name": "hide_emitters", "value": "true"})
        for parent in list(root.iter()):
            for child in list(parent):
                if child.tag == "emitter":
                    parent.remove(child)
        if self.size:
            sensor = root.find("sensor")
            if sensor is None:
                raise SrbfError(f"{self.path}: scene has no <sensor>")
            film = sensor.find("film")
            if film is None:
                film = ET.SubElement(sensor, "film", {"type": "hdrfilm"})
            for name, val in (("width", self.size[0]), ("height", self.size[1])):
                el = next((e for e in film if e.get("name") == name), None)
                if el is None:
                    el = ET.SubElement(film, "integer", {"name": name})
                el.tag = "integer"
                el.set("value", str(val))
            for e in list(film):  # a crop window would not match the new size
                if e.get("name") in ("crop_offset_x", "crop_offset_y", "crop_width", "crop_height"):
                    film.remove(e)
        if emitter_xml:
            root.append(ET.fromstring(emitter_xml))
        return ET.tostring(root, encoding="unicode")


class LoadedScene:
    """A scene loaded once with a light of one kind; only the light moves afterwards.

    Parameters
    ----------
    spec : SceneSpec
    light : {'directional', 'point', 'spot', 'envmap', 'area'}
    """

    def __init__(self, spec: SceneSpec, light: str = "directional", irradiance: float = math.pi, **light_kw):
        self.spec = spec
        self.mi = mi = load_mitsuba(spec.variant)
        self.light = light
        if spec.n_emitters_removed:
            log.warning("%s: removed %d emitter(s) from the scene; the pipeline adds its own light", spec.path, spec.n_emitters_removed)
        if light == "directional":
            em = (
                f'<emitter type="directional" id="{LIGHT_ID}"><vector name="direction" value="0,0,-1"/>'
                f'<rgb name="irradiance" value="{irradiance!r}"/></emitter>'
            )
        elif light == "point":
            em = (
                f'<emitter type="point" id="{LIGHT_ID}"><point name="position" value="{_fmt(light_kw["position"])}"/>'
                f'<rgb name="intensity" value="{_fmt(np.broadcast_to(light_kw.get("intensity", 1.0), (3,)))}"/></emitter>'
            )
        elif light == "spot":
            em = (
                f'<emitter type="spot" id="{LIGHT_ID}"><transform name="to_world"><lookat origin="{_fmt(light_kw["position"])}" '
                f'target="{_fmt(light_kw["target"])}" up="{_fmt(_any_up(np.subtract(light_kw["target"], light_kw["position"])))}"/></transform>'
                f'<rgb name="intensity" value="{_fmt(np.broadcast_to(light_kw.get("intensity", 1.0), (3,)))}"/>'
                f'<float name="cutoff_angle" value="{float(light_kw["cutoff_angle"])!r}"/>'
                f'<float name="beam_width" value="{float(light_kw["beam_width"])!r}"/></emitter>'
            )
        elif light == "envmap":  # a lat-long map, its Y axis on the pole (srbf.relight.envmaps.to_world_matrix)
            M = np.eye(4)
            M[:3, :3] = np.asarray(light_kw["to_world"], np.float64)
            em = (
                f'<emitter type="envmap" id="{LIGHT_ID}"><string name="filename" value="{light_kw["filename"]}"/>'
                f'<float name="scale" value="{float(light_kw.get("scale", 1.0))!r}"/>'
                f'<transform name="to_world"><matrix value="{" ".join(repr(float(x)) for x in M.ravel())}"/></transform></emitter>'
            )
        elif light == "area":  # Mitsuba's rectangle ([-1, 1]², normal +z) carried onto C ± U/2 ± V/2, black, one-sided
            C, U, V = (np.asarray(light_kw[k], np.float64) for k in ("centre", "edge_u", "edge_v"))
            n = np.cross(U, V)
            n = n / np.linalg.norm(n)
            M = np.eye(4)
            M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = U / 2, V / 2, n, C
            em = (
                f'<shape type="rectangle"><transform name="to_world"><matrix value="{" ".join(repr(float(x)) for x in M.ravel())}"/></transform>'
                f'<bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>'
                f'<emitter type="area" id="{LIGHT_ID}"><rgb name="radiance" value="{_fmt(np.broadcast_to(light_kw.get("radiance", 1.0), (3,)))}"/>'
                f'</emitter></shape>'
            )
        else:
            raise SrbfError(f"unknown light type {light!r}")
        fr = mi.file_resolver() if hasattr(mi, "file_resolver") else mi.Thread.thread().file_resolver()
        for d in reversed(spec.search_dirs):
            if d not in [str(p) for p in fr]:
                fr.prepend(d)
        try:
            self.scene = mi.load_string(spec.xml(em, hide_emitters=light in ("envmap", "area")))
        except Exception as e:
            msg = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
            raise SrbfError(f"{spec.path}: Mitsuba could not load the scene: {msg}") from None
        if not self.scene.sensors():
            raise SrbfError(f"{spec.path}: scene has no sensor")
        self.sensor = self.scene.sensors()[0]
        self.params = mi.traverse(self.scene)
        film = self.sensor.film()
        self.width, self.height = (int(v) for v in film.crop_size())
        self.spp = spec.spp or int(self.sensor.sampler().sample_count())

    # -- camera ------------------------------------------------------------------------
    def camera(self) -> dict:
        p = self.mi.traverse(self.sensor)
        cam = {"to_world": np.array(p["to_world"].matrix, dtype=np.float64).reshape(4, 4).tolist()}
        if "x_fov" in p:
            cam["fov"] = float(np.array(p["x_fov"]).ravel()[0])
            cam["fov_axis"] = "x"
        cam["type"] = self.sensor.class_().name() if hasattr(self.sensor, "class_") else type(self.sensor).__name__
        return cam

    def camera_up(self) -> np.ndarray:
        m = np.array(self.camera()["to_world"])
        return m[:3, 1] / np.linalg.norm(m[:3, 1])

    # -- rendering ---------------------------------------------------------------------
    def set_direction(self, L) -> None:
        """Point the directional light so that it shines *along* ``-L``."""
        mi = self.mi
        L = np.asarray(L, dtype=np.float64)
        d = -L
        self.params[f"{LIGHT_ID}.to_world"] = mi.ScalarTransform4f().look_at(
            origin=[0, 0, 0], target=d.tolist(), up=_any_up(d).tolist()
        )
        self.params.update()

    def render(self) -> np.ndarray:
        """Render with the current light: ``(H, W, 3)`` float32 linear RGB."""
        img = self.mi.render(self.scene, spp=self.spp, seed=self.spec.seed)
        out = np.array(img, dtype=np.float32)
        if out.ndim == 3 and out.shape[2] > 3:
            out = out[..., :3]
        return np.ascontiguousarray(out)

    def render_direction(self, L, rows=None, seed: int | None = None) -> np.ndarray:
        """The image under direction ``L``; ``rows=(y0, y1)``: only those lines, through the
        film's crop window (memory for that window only), with ``seed`` if given."""
        self.set_direction(L)
        if rows is None:
            return self.render()
        return self.render_window(*rows, seed=seed)

    def _crop(self, y0: int, y1: int) -> None:
        mi = self.mi
        p = mi.traverse(self.sensor)
        p["film.crop_offset"] = mi.ScalarPoint2u(0, int(y0))
        p["film.crop_size"] = mi.ScalarVector2u(self.width, int(y1 - y0))
        p.update()

    def render_window(self, y0: int, y1: int, seed: int | None = None) -> np.ndarray:
        """Lines ``y0 <= y < y1`` of the image with the current light: ``(y1 - y0, W, 3)``.
        The film's crop window is set for it and put back to the whole film after."""
        if not (0 <= y0 < y1 <= self.height):
            raise SrbfError(f"window lines {y0}..{y1} are outside the film's {self.height}")
        whole = (y0, y1) == (0, self.height)
        if not whole:
            self._crop(y0, y1)
        try:
            img = self.mi.render(self.scene, spp=self.spp, seed=self.spec.seed if seed is None else int(seed))
        finally:
            if not whole:
                self._crop(0, self.height)
        out = np.array(img, dtype=np.float32)
        if out.ndim == 3 and out.shape[2] > 3:
            out = out[..., :3]
        return np.ascontiguousarray(out)

    def render_aov(self, sub: int = 4, rows=None):
        """Per-pixel world position, shading normal and coverage by ray casting.

        ``sub × sub`` stratified rays per pixel; coverage is the fraction that hit,
        position the mean hit point, normal the normalized mean shading normal
        (turned to face the camera).  Returns ``(P (H,W,3), N (H,W,3), A (H,W))``;
        ``rows=(y0, y1)``: those lines only (the same values as in the whole image's).
        """
        mi = self.mi
        import drjit as dr

        y0, y1 = rows if rows is not None else (0, self.height)
        W, H, S = self.width, int(y1 - y0), int(sub)
        n = W * H * S * S
        idx = dr.arange(mi.UInt32, n)
        pix = idx // (S * S)
        s = idx % (S * S)
        x = mi.Float(pix % W) + (mi.Float(s % S) + 0.5) / S
        y = mi.Float(pix // W + int(y0)) + (mi.Float(s // S) + 0.5) / S
        H = self.height
        ray, _ = self.sensor.sample_ray(mi.Float(0.0), mi.Float(0.5), mi.Point2f(x / W, y / H), mi.Point2f(0.5, 0.5))
        si = self.scene.ray_intersect(ray)
        valid = si.is_valid()
        nrm = si.sh_frame.n
        flip = dr.dot(nrm, ray.d) > 0
        nrm = dr.select(flip, -nrm, nrm)
        Hw = int(y1 - y0)
        Pn = np.array(dr.select(valid, si.p, 0.0)).reshape(3, -1).T.reshape(Hw, W, S * S, 3)
        Nn = np.array(dr.select(valid, nrm, 0.0)).reshape(3, -1).T.reshape(Hw, W, S * S, 3)
        V = np.array(valid).astype(np.float32)
        H = int(y1 - y0)
        V = V.reshape(H, W, S * S)
        cnt = V.sum(axis=2)
        A = (cnt / (S * S)).astype(np.float32)
        with np.errstate(invalid="ignore", divide="ignore"):
            Pm = np.where(cnt[..., None] > 0, Pn.sum(axis=2) / np.maximum(cnt, 1)[..., None], 0.0)
            Nm = Nn.sum(axis=2)
            nl = np.linalg.norm(Nm, axis=-1, keepdims=True)
            Nm = np.where(nl > 1e-12, Nm / np.maximum(nl, 1e-12), 0.0)
        return Pm.astype(np.float32), Nm.astype(np.float32), A


def _any_up(d) -> np.ndarray:
    d = np.asarray(d, dtype=np.float64)
    d = d / np.linalg.norm(d)
    up = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    return up
