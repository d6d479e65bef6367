"""The Viser web page over a :class:`~dhagrasp_warp.view.scene.ViewData`: a dropdown over objects,
a slider over grasps, the grasp's numbers, part and contact maps, SymOpt and validation playback."""

from __future__ import annotations

import threading
import time

import numpy as np

from .scene import HAND_PART_RGB, HAND_RGB, ViewData, matrix_quat

PLAY_FPS = 20.0


def _markdown(numbers: dict) -> str:
    if not numbers:
        return "_no stored numbers_"
    rows = []
    for k, v in numbers.items():
        if isinstance(v, float):
            v = f"{v:.4g}"
        elif isinstance(v, list):
            v = "[" + ", ".join(f"{x:.3g}" if isinstance(x, float) else str(x) for x in v) + "]"
        rows.append(f"| {k} | {v} |")
    return "| quantity | value |\n|---|---|\n" + "\n".join(rows)


class Viewer:
    """Builds the page on ``server`` (a ``viser.ViserServer``) and keeps it in step with the GUI."""

    def __init__(self, server, data: ViewData):
        self.server, self.data = server, data
        self.lock = threading.RLock()
        self._playing: str | None = None
        gui = server.gui
        server.scene.set_up_direction("+z")
        server.scene.configure_environment_map("studio", environment_intensity=0.35)  # keep hand colours
        self.object_pick = gui.add_dropdown("object", tuple(data.codes), initial_value=data.codes[0])
        self.grasp = gui.add_slider("grasp", min=0, max=max(data.count(data.codes[0]) - 1, 1), step=1,
                                    initial_value=0)
        self.contacts = gui.add_dropdown("object colours", ("parts", "contact map C", "part map P"),
                                         initial_value="parts")
        with gui.add_folder("SymOpt playback"):
            self.traj_step = gui.add_slider("step", min=0, max=1, step=1, initial_value=0, disabled=True)
            self.traj_play = gui.add_button("play optimisation", disabled=True)
        with gui.add_folder("validation trial"):
            self.trial_pick = gui.add_dropdown("trial", ("none",), initial_value="none")
            self.trial_time = gui.add_slider("frame", min=0, max=1, step=1, initial_value=0, disabled=True)
            self.trial_play = gui.add_button("play trial", disabled=True)
        self.info = gui.add_markdown("")
        self.object_pick.on_update(lambda _: self.select_object())
        self.grasp.on_update(lambda _: self.show_grasp())
        self.contacts.on_update(lambda _: self.show_colours())
        self.traj_step.on_update(lambda _: self.show_step())
        self.trial_pick.on_update(lambda _: self.select_trial())
        self.trial_time.on_update(lambda _: self.show_frame())
        self.traj_play.on_click(lambda _: self.play(self.traj_step))
        self.trial_play.on_click(lambda _: self.play(self.trial_time))
        self.select_object()

    # ------------------------------------------------------------------ scene updates
    @property
    def code(self) -> str:
        return self.object_pick.value

    @property
    def index(self) -> int:
        return int(self.grasp.value)

    def select_object(self) -> None:
        with self.lock:
            n = self.data.count(self.code)
            self.grasp.max = max(n - 1, 1)
            self.grasp.disabled = n < 2
            if self.grasp.value > n - 1:
                self.grasp.value = 0
            self.show_grasp()
            verts = np.concatenate([p.vertices for p in self.data.object_parts(self.code, 0)])
            centre, size = 0.5 * (verts.max(0) + verts.min(0)), float(np.ptp(verts, axis=0).max())
            self.server.initial_camera.look_at = tuple(centre)
            direction = np.array([0.55, -0.7, 0.45]) / np.linalg.norm([0.55, -0.7, 0.45])
            self.server.initial_camera.position = tuple(centre + direction * 2.2 * max(size, 0.05))

    def show_grasp(self) -> None:
        with self.lock:
            code, i = self.code, self.index
            if i >= self.data.count(code):
                return
            self.server.scene.reset()
            self.object_frame = self.server.scene.add_frame("/object", show_axes=False)
            self.show_colours()
            self.show_hands(self.data.poses(code, i))
            self.info.content = f"**{code}** grasp {i} of {self.data.count(code)}\n\n" + _markdown(
                self.data.numbers(code, i))
            self.traj = self.data.trajectory(code, i)
            steps = 0 if self.traj is None else len(self.traj["right"])
            self.traj_step.max, self.traj_step.value = max(steps - 1, 1), 0
            self.traj_step.disabled = self.traj_play.disabled = steps < 2
            self.trials = {m.title: m for m in self.data.motions(code, i)}
            self.trial_pick.options = ("none", *self.trials)
            self.trial_pick.value = "none"
            self.select_trial()

    def show_hands(self, poses: dict) -> None:
        for piece in self.data.hand_meshes(poses):
            self.server.scene.add_mesh_simple(f"/hands/{piece.name.split()[0]}", piece.vertices, piece.faces,
                                              color=piece.rgb, flat_shading=False)

    def show_colours(self) -> None:
        with self.lock:
            code, i, mode = self.code, self.index, self.contacts.value
            for p, piece in enumerate(self.data.object_parts(code, i)):
                rgb = piece.rgb if mode == "parts" else (200, 200, 200)
                self.server.scene.add_mesh_simple(f"/object/mesh{p}", piece.vertices, piece.faces, color=rgb)
            if mode == "parts":
                self.server.scene.add_point_cloud("/object/contacts", np.zeros((0, 3), np.float32),
                                                  colors=(0, 0, 0), visible=False)
                return
            points, maps = self.data.contact_points(code, i)
            colours = np.full((len(points), 3), 200.0)
            for side, (c, part) in maps.items():
                if mode == "contact map C":
                    mix = c[:, None] * (np.array(HAND_RGB[side]) - 200.0)
                    colours = np.where(c[:, None] > 0, 200.0 + mix, colours)
                else:
                    has = part < len(HAND_PART_RGB)
                    colours[has] = np.asarray(HAND_PART_RGB)[part[has]]
            size = 0.004 * max(float(np.ptp(points, axis=0).max()), 0.05) / 0.2
            self.server.scene.add_point_cloud("/object/contacts", points.astype(np.float32),
                                              colors=colours.astype(np.uint8), point_size=size,
                                              point_shape="circle")

    def show_step(self) -> None:
        with self.lock:
            if self.traj is not None:
                t = min(int(self.traj_step.value), len(self.traj["right"]) - 1)
                self.show_hands({side: poses[t] for side, poses in self.traj.items()})

    def select_trial(self) -> None:
        with self.lock:
            m = self.trials.get(self.trial_pick.value)
            frames = 0 if m is None else len(m.positions)
            self.trial_time.max, self.trial_time.value = max(frames - 1, 1), 0
            self.trial_time.disabled = self.trial_play.disabled = frames < 2
            self.show_frame()

    def show_frame(self) -> None:
        with self.lock:
            m = self.trials.get(self.trial_pick.value)
            if m is None:
                self.object_frame.wxyz, self.object_frame.position = (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
                return
            rot, shift = m.relative(min(int(self.trial_time.value), len(m.positions) - 1))
            self.object_frame.wxyz, self.object_frame.position = matrix_quat(rot), shift

    def play(self, slider) -> None:
        """Step ``slider`` from 0 to its end at PLAY_FPS in a background thread."""
        def run():
            for t in range(int(slider.max) + 1):
                slider.value = t
                time.sleep(1.0 / PLAY_FPS)

        threading.Thread(target=run, daemon=True).start()


def serve(folder, validation=None, host: str = "127.0.0.1", port: int = 8080, verbose: bool = False):
    """Open ``folder`` (and ``validation``), start the page; returns (server, viewer)."""
    import viser

    data = ViewData(folder, validation)
    first = data.codes[0]  # bad input fails here, before the server starts
    data.count(first), data.object_parts(first, 0), data.trajectory(first, 0), data.motions(first, 0)
    server = viser.ViserServer(host=host, port=port, verbose=verbose)
    return server, Viewer(server, data)
