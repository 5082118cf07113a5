"""The simulated world of one object: its compiled scene (hand, table, object), the gaze
generator and the head camera's renderer, built once and reused for every trial of that object.

Trials of an object always run in a scene holding only that object, so the protocol run, the
grasp check and the Gymnasium environment see exactly the same physics (a multi-object scene
agrees only to rounding).  :class:`WorldCache` keeps the most recently used worlds (each holds an
OpenGL context once it has rendered) and closes the ones it drops.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Optional, Tuple


class World:
    """Scene, gaze generator and (lazily) a renderer for one catalog object."""

    def __init__(self, spec, size: Tuple[int, int] = (480, 270)) -> None:
        from sim.gaze import GazeSynth
        from sim.scene import Scene

        self.spec = spec
        self.name = spec.name
        self.scene = Scene([spec])
        self.gaze = GazeSynth(self.scene)
        self.size = (int(size[0]), int(size[1]))
        self._renderer = None
        self._gazes = {}
        #: what the camera sees changed (``sim.render.Renderer.render``'s ``decorate``), or None
        self.decorate = None

    def use_artifacts(self, levels):
        """Draw the vision factors of ``levels`` (``envs.artifacts``) from now on and return the
        gaze generator with its gaze factors (the default one when there are none)."""
        from envs.artifacts import gaze_config, scene_decorator
        from sim.gaze import GazeConfig

        self.decorate = scene_decorator(levels, self.scene, self.name)
        return self.gaze_for(gaze_config(GazeConfig(), levels) if levels else None)

    def gaze_for(self, config):
        """The scene's gaze generator with ``config`` (a ``sim.gaze.GazeConfig``; None: the default)."""
        if config is None:
            return self.gaze
        from sim.gaze import GazeSynth

        if config not in self._gazes:  # GazeConfig is frozen: hashable by value
            self._gazes[config] = GazeSynth(self.scene, config)
        return self._gazes[config]

    @property
    def renderer(self):
        """The head camera's renderer, created on first use (one GL context per world)."""
        if self._renderer is None:
            from sim.render import Renderer

            self._renderer = Renderer(self.scene, width=self.size[0], height=self.size[1])
        return self._renderer

    @property
    def has_renderer(self) -> bool:
        return self._renderer is not None

    def render(self, size: Optional[Tuple[int, int]] = None):
        """An RGB frame of the current state at ``size`` (default the world's)."""
        r = self.renderer
        w, h = size or self.size
        if (r.width, r.height) != (w, h):
            r.resize(w, h)
        return r.render(rgb=True, decorate=self.decorate).rgb

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class WorldCache:
    """Worlds by object name, the ``capacity`` most recently used kept."""

    def __init__(self, catalog=None, capacity: int = 1, size: Tuple[int, int] = (480, 270)) -> None:
        if capacity < 1:
            raise ValueError(f"WorldCache capacity must be >= 1, got {capacity}")
        if catalog is None:
            from sim.catalog import Catalog

            catalog = Catalog()
        self.catalog = catalog
        self.capacity = int(capacity)
        self.size = size
        self._worlds: "OrderedDict[str, World]" = OrderedDict()

    def get(self, name: str) -> World:
        w = self._worlds.pop(name, None)
        if w is None:
            w = World(self.catalog[name], self.size)
        self._worlds[name] = w
        while len(self._worlds) > self.capacity:
            _, old = self._worlds.popitem(last=False)
            old.close()
        return w

    @property
    def open_renderers(self) -> int:
        return sum(w.has_renderer for w in self._worlds.values())

    def close(self) -> None:
        for w in self._worlds.values():
            w.close()
        self._worlds.clear()

    def __len__(self) -> int:
        return len(self._worlds)
