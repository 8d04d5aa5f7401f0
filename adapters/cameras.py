"""Camera observations of MuJoCo envs (Meta-World, robosuite, Gymnasium MuJoCo), rendered on
the CPU only when an observation's image is read.

:class:`CameraObservation` turns an env's observation into ``{"image": uint8 [H, W, 3],
"state": the env's own observation}``. Its observations are
read-only mappings (:class:`CameraObs`) whose image is computed on first read, the
``lazy_layout`` protocol of :class:`~sva_gym.data.obs.LazyObs`: a step copies the few arrays the renderer reads
(body, geom, site, camera and light poses: about 10 us) and renders only if someone reads
``obs["image"]``. A search's leaf rollouts step the env hundreds of times per decision with a
policy that reads ``obs["state"]``; those observations are never rendered. The samples'
observations (one per searched state, shared by its candidates) render when the dataset
reads or saves them, and the act step renders one frame per decision.

Rendering never touches the env's simulation: the frame is drawn from a private copy of
the model and a private ``mjData`` into which the copied poses are written, so
``sva_gym.check_restore`` stays bit-exact with the wrapper on top (tests/test_cameras.py).
A frame read after the env moved on still shows the state it was taken in.

Speed (``MUJOCO_GL=egl``, Mesa's llvmpipe on this machine's 2 shared cores; Meta-World
push-v3, camera "corner", measured by scratch benchmarks, see docs/pixels.md): MuJoCo's
defaults cost 135 ms per 64 x 64 frame (141 at 84 x 84); without multisampling 98 ms;
without shadows too 12 ms; without reflections and skybox 9 ms (13 ms at 128 x 128). The
shadow map (4096 px) is the cost; this renderer turns shadows, reflections, skybox and
multisampling off by default.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from sva_gym.errors import require_package

mujoco = require_package("mujoco", extra="metaworld")

__all__ = ["CameraObs", "CameraObservation", "MujocoCamera", "RenderStats", "find_mujoco"]

# what mjv_updateScene reads from mjData for a scene of bodies, geoms, sites, cameras and
# lights (the poses), plus the joint and mocap state it reads for decorations
_POSE_FIELDS = ("qpos", "mocap_pos", "mocap_quat", "xpos", "xquat", "xmat", "xipos", "ximat",
                "geom_xpos", "geom_xmat", "site_xpos", "site_xmat", "cam_xpos", "cam_xmat",
                "light_xpos", "light_xdir", "subtree_com", "ten_wrapadr", "ten_wrapnum",
                "wrap_obj", "wrap_xpos", "flexvert_xpos", "flexelem_aabb", "skin_bonevertadr")


@dataclass
class RenderStats:
    """Frames rendered and the seconds they took (an object, so restores leave it alone)."""

    frames: int = 0
    seconds: float = 0.0
    captures: int = 0

    @property
    def ms_per_frame(self) -> float:
        return 1000.0 * self.seconds / max(self.frames, 1)


def find_mujoco(env: gym.Env) -> tuple[Any, Any]:
    """``(mjModel, mjData)`` of a MuJoCo env: ``env.unwrapped.model/.data`` (Meta-World,
    Gymnasium MuJoCo) or ``env.unwrapped.sim.model._model/.data._data`` (robosuite)."""
    u = env.unwrapped
    model, data = getattr(u, "model", None), getattr(u, "data", None)
    if isinstance(model, mujoco.MjModel) and isinstance(data, mujoco.MjData):
        return model, data
    sim = getattr(u, "sim", None) or getattr(getattr(u, "env", None), "sim", None)
    if sim is not None:
        model = getattr(sim.model, "_model", sim.model)
        data = getattr(sim.data, "_data", sim.data)
        if isinstance(model, mujoco.MjModel) and isinstance(data, mujoco.MjData):
            return model, data
    raise TypeError(f"{type(u).__name__} is not a MuJoCo env this wrapper knows (no "
                    "model/data or sim.model/sim.data); render it yourself and give a LazyObs")


class MujocoCamera:
    """An offscreen renderer of one camera of a MuJoCo model, tuned for a software GL.

    Args:
        model: the env's ``mjModel`` (copied; the copy's visual settings are changed).
        camera: a camera name or id of the model (``-1``: the free camera).
        size: ``(height, width)`` of the frames.
        shadows, reflections, skybox: MuJoCo's render flags (all off by default: shadows
            cost 90% of a frame under Mesa).
        multisample: keep the model's multisampling (``offsamples``; off by default).
        flip: flip the frames vertically (Meta-World's ``"corner"`` camera looks upside down).
    """

    def __init__(self, model: Any, *, camera: str | int, size: tuple[int, int] = (64, 64),
                 shadows: bool = False, reflections: bool = False, skybox: bool = False,
                 multisample: bool = False, flip: bool = False):
        self.flip = bool(flip)
        self.height, self.width = (int(size[0]), int(size[1]))
        self.model = copy.copy(model)  # mj_copyModel: the env's model is never written
        vis = self.model.vis
        if not multisample:
            vis.quality.offsamples = 0
        vis.global_.offwidth = max(vis.global_.offwidth, self.width)
        vis.global_.offheight = max(vis.global_.offheight, self.height)
        if isinstance(camera, str):
            cam_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
            if cam_id < 0:
                names = [self.model.camera(i).name for i in range(self.model.ncam)]
                raise ValueError(f"no camera {camera!r} in the model; it has {names}")
        else:
            cam_id = int(camera)
        self.camera = cam_id
        self.data = mujoco.MjData(self.model)
        self.renderer = mujoco.Renderer(self.model, self.height, self.width)
        flags = self.renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(shadows)
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = bool(reflections)
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = bool(skybox)
        self.fields = tuple(f for f in _POSE_FIELDS
                            if getattr(self.data, f, None) is not None and getattr(self.data, f).size)
        self.stats = RenderStats()

    def capture(self, data: Any) -> tuple[np.ndarray, ...]:
        """Copies of what a frame of ``data`` needs (its poses); cheap, no rendering."""
        self.stats.captures += 1
        return tuple(getattr(data, f).copy() for f in self.fields)

    def render(self, captured: tuple[np.ndarray, ...]) -> np.ndarray:
        """The ``[H, W, 3]`` uint8 frame of a :meth:`capture`, drawn in the private mjData."""
        t0 = time.perf_counter()
        d = self.data
        for f, v in zip(self.fields, captured, strict=True):
            getattr(d, f)[...] = v
        r = self.renderer
        r.update_scene(d, camera=self.camera)
        # update_scene keeps the scene's flags; render() returns a fresh array
        img = r.render()
        if self.flip:
            img = np.ascontiguousarray(img[::-1])
        self.stats.frames += 1
        self.stats.seconds += time.perf_counter() - t0
        return img

    def close(self) -> None:
        self.renderer.close()


class CameraObs(Mapping):
    """A camera env's observation: ``state`` now, ``image`` rendered on first read (then kept).

    It follows the ``lazy_layout`` protocol of :class:`~sva_gym.data.obs.LazyObs`, so a
    dataset learns its layout without rendering it.
    """

    __slots__ = ("_values", "_make", "_key", "_shape")

    def __init__(self, values: dict[str, Any], key: str, make: Any, shape: tuple[int, ...]):
        self._values, self._key, self._make, self._shape = values, key, make, shape

    def __getitem__(self, key: str) -> Any:
        if key == self._key and self._make is not None:
            self._values[key], self._make = self._make(), None
        return self._values[key]

    def __iter__(self) -> Iterator[str]:
        return iter(sorted({*self._values, self._key}))

    def __len__(self) -> int:
        return len({*self._values, self._key})

    def __contains__(self, key: object) -> bool:
        return key == self._key or key in self._values

    def lazy_layout(self) -> dict[str, tuple[tuple[int, ...], str]]:
        return {} if self._make is None else {self._key: (self._shape, "uint8")}

    def pending(self) -> tuple[str, ...]:
        return tuple(self.lazy_layout())

    def __repr__(self) -> str:
        state = "rendered" if self._make is None else "not rendered"
        return f"CameraObs({self._key}: uint8{list(self._shape)} ({state}), keys={list(self)})"


class CameraObservation(gym.Wrapper):
    """``{"image": [H, W, 3] uint8, "state": obs}`` observations of a MuJoCo env, the image
    rendered (offscreen, on the CPU) only when it is read.

    >>> import os; os.environ.setdefault("MUJOCO_GL", "egl")  # doctest: +SKIP
    >>> from sva_gym.adapters.metaworld import make_metaworld  # doctest: +SKIP
    >>> env = CameraObservation(make_metaworld("push-v3"), camera="corner", size=(64, 64))  # doctest: +SKIP
    >>> obs, info = env.reset(seed=0)  # doctest: +SKIP
    >>> obs["image"].shape, obs["state"].shape  # doctest: +SKIP
    ((64, 64, 3), (39,))

    Args:
        env: a Meta-World, robosuite or Gymnasium MuJoCo env (see :func:`find_mujoco`).
        camera: the camera's name or id.
        size: ``(height, width)``.
        lazy: render when ``obs["image"]`` is read (default); ``False`` renders every step.
        image_key, state_key: the dict's keys.
        **render: :class:`MujocoCamera` settings (``shadows``, ``reflections``, ``flip``, ...).

    ``stats`` (a :class:`RenderStats`) counts the frames and their seconds.
    """

    def __init__(self, env: gym.Env, *, camera: str | int = "corner", size: tuple[int, int] = (64, 64),
                 lazy: bool = True, image_key: str = "image", state_key: str = "state",
                 **render: Any):
        super().__init__(env)
        self._model, self._data = find_mujoco(env)
        self._settings = {"camera": camera, "size": size, **render}
        self.camera = MujocoCamera(self._model, **self._settings)
        self.lazy = bool(lazy)
        self.image_key, self.state_key = image_key, state_key
        h, w = self.camera.height, self.camera.width
        self.observation_space = gym.spaces.Dict({
            image_key: gym.spaces.Box(0, 255, (h, w, 3), np.uint8),
            state_key: env.observation_space,
        })

    @property
    def stats(self) -> RenderStats:
        return self.camera.stats

    def observe(self, obs: Any) -> CameraObs:
        """The dict observation of the env's current simulation state and its ``obs``."""
        cam = self.camera
        captured = cam.capture(self._data)
        out = CameraObs({self.state_key: obs}, self.image_key, lambda: cam.render(captured),
                        (cam.height, cam.width, 3))
        if not self.lazy:
            out[self.image_key]
        return out

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        model, data = find_mujoco(self.env)
        if model is not self._model:  # robosuite's hard reset builds a new model and sim
            stats, settings = self.camera.stats, self._settings
            self.camera = MujocoCamera(model, **settings)  # the old one's GL context goes with it
            self.camera.stats = stats
        self._model, self._data = model, data
        return self.observe(obs), info

    def step(self, action: Any):
        obs, r, terminated, truncated, info = self.env.step(action)
        return self.observe(obs), r, terminated, truncated, info

    def close(self) -> None:
        self.camera.close()
        super().close()
