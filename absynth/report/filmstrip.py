"""A reach as MuJoCo renders it: a filmstrip of key frames (a still, on the page) and a
video of the whole reach (``reach.mp4``, encoded with imageio-ffmpeg), with the target
and the cuff forces drawn in the scene and, on the video, the field's torque."""

import os

import numpy as np

FORCE_SCALE = 0.05  # m of arrow per N of cuff force
VIDEO_FPS = 25
BACKGROUND = (238, 241, 245)  # light grey-blue behind the scene


def renderer_available():
    """Whether MuJoCo can render offscreen here (MUJOCO_GL=egl or osmesa, with its library)."""
    return os.environ.get("MUJOCO_GL") in ("egl", "osmesa")


def shown_point(tr) -> int:
    """The pointing a film shows: the first of the imposed non-natural field (mode 3's), else
    the first with a field at all, else the first."""
    conditions = [str(c) for c in tr["condition"].values]
    for key in ("mode 3", "exposure"):
        hits = [i for i, c in enumerate(conditions) if c.split(":", 1)[0].strip() == key]
        if hits:
            return hits[0]
    power = np.abs(tr["power"].values).mean(axis=-1) if "power" in tr else np.zeros(1)
    return int(np.argmax(power)) if power.any() else 0


def add_to(rep, tr, manifest, point=None, frames=5):
    """The filmstrip (and, where imageio-ffmpeg is installed, the video) of one reach."""
    if not renderer_available():
        rep.notes.append(
            "no filmstrip or video: MuJoCo has no offscreen renderer here (set MUJOCO_GL=egl "
            "or MUJOCO_GL=osmesa with libEGL or libOSMesa installed)"
        )
        return
    point = shown_point(tr) if point is None else point
    t = tr["time"].values
    end = float(tr["reach_window"].values[point]) if "reach_window" in tr else t[-1]
    try:
        stills = render(tr, point, np.linspace(0.0, min(end, t[-1]), frames))
    except Exception as e:  # noqa: BLE001 - a renderer that fails is reported, not fatal
        rep.notes.append(f"no filmstrip: the renderer failed ({type(e).__name__}: {e})")
        return
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(stills), figsize=(2.3 * len(stills), 2.5), layout="constrained")
    for ax, img, s in zip(axes, stills, np.linspace(0, 1, len(stills)), strict=True):
        ax.imshow(img)
        ax.set_title(f"{100 * s:.0f} % of the reach", fontsize=8)
        ax.axis("off")
    condition = str(tr["condition"].values[point])
    fig.suptitle(condition, fontsize=9)
    caption = (
        f"Key frames of one reach ({condition}): the arm (skin), ABLE (grey), the target "
        f"(green), the cuff forces the exo applies (orange arrows, {FORCE_SCALE * 100:g} cm "
        "per N)."
    )
    rep.add("filmstrip", "filmstrip", fig, caption)
    video = write_video(tr, point, rep.out / "reach.mp4", min(end + 0.3, t[-1]))
    if video is not None:
        rep.video = (video.name, "filmstrip.png", f"The whole reach at {VIDEO_FPS} frames/s. "
                     + caption.replace("Key frames of one reach", "The same reach")
                     + " Above it, the field's torque |tau_c| and power.")  # fmt: skip


def render(tr, point, times, size=(360, 320), overlay=False):
    """Frames (H, W, 3) of pointing ``point`` at ``times`` [s]: the coupled model posed from
    its traces, the target a green sphere, each cuff force an orange arrow; with
    ``overlay``, the field's torque and power written over each frame."""
    import mujoco

    from absynth.sim import plant as plant_lib

    m = plant_lib.compose()
    m.vis.headlight.ambient[:] = 0.45  # lit from the viewer, soft: the arm's shape reads
    m.vis.headlight.diffuse[:] = 0.55
    lay = plant_lib.Layout.of(m)
    d = mujoco.MjData(m)
    t = tr["time"].values
    picks = np.clip(np.searchsorted(t, times), 0, len(t) - 1)
    target = np.asarray(tr["plan"].values[point, -1], float)  # where the plan ends: the aim
    hand = np.asarray(tr["hand"].values[point], float)
    cam = mujoco.MjvCamera()  # framed on the reach: from the start to the target
    cam.lookat[:] = 0.5 * (hand[0] + target) + np.array([-0.08, 0.0, 0.14])
    cam.distance, cam.azimuth, cam.elevation = 1.1, 200.0, -20.0
    height, width = size
    frames = []
    with mujoco.Renderer(m, height, width) as renderer:
        for i in picks:
            d.qpos[lay.exo_qpos] = tr["q"].values[point, i]
            d.qpos[lay.arm_qpos] = tr["arm_q"].values[point, i]
            mujoco.mj_kinematics(m, d)
            renderer.update_scene(d, camera=cam)
            scene = renderer.scene
            _add_geom(scene, mujoco.mjtGeom.mjGEOM_SPHERE, [0.022, 0, 0], target, None,
                      [0.1, 0.75, 0.25, 1.0])  # fmt: skip
            for site, key in (("arm_cuff_upper", "cuff_force_upper"),
                              ("arm_cuff_wrist", "cuff_force_wrist")):  # fmt: skip
                start = d.site_xpos[lay.site[site]]
                end = start + FORCE_SCALE * tr[key].values[point, i]
                _add_geom(scene, mujoco.mjtGeom.mjGEOM_ARROW, None, start, end,
                          [1.0, 0.55, 0.0, 1.0])  # fmt: skip
            image = renderer.render().copy()
            image[(image == 0).all(axis=-1)] = BACKGROUND  # nothing drawn: the clear colour
            if overlay:
                image = _text(image, tr, point, i)
            frames.append(image)
    return frames


def _add_geom(scene, kind, size, start, end, rgba):
    import mujoco

    if scene.ngeom >= scene.maxgeom:
        return
    g = scene.geoms[scene.ngeom]
    size = np.zeros(3) if size is None else np.asarray(size, float)
    mujoco.mjv_initGeom(
        g, kind, size, np.asarray(start, float), np.eye(3).ravel(), np.asarray(rgba, float)
    )
    g.emission = 0.5  # drawn bright whatever the light
    if end is not None:
        mujoco.mjv_connector(g, kind, 0.006, np.asarray(start, float), np.asarray(end, float))
    scene.ngeom += 1


def _text(image, tr, point, i):
    """The frame with the time, the field's torque norm and its power written on it."""
    from PIL import Image, ImageDraw

    tau = float(np.linalg.norm(tr["tau_c"].values[point, i]))
    power = float(tr["power"].values[point, i]) if "power" in tr else float("nan")
    words = f"t = {tr['time'].values[i]:.2f} s   |tau_c| = {tau:.2f} N m   power = {power:+.2f} W"
    img = Image.fromarray(image)
    draw = ImageDraw.Draw(img)
    draw.rectangle([0, 0, img.width, 16], fill=(255, 255, 255))
    draw.text((4, 2), words, fill=(20, 20, 20))
    return np.asarray(img)


def write_video(tr, point, path, until):
    """``path``: the reach from 0 to ``until`` [s] as an H.264 video; None where no encoder
    (imageio-ffmpeg) is installed."""
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401 - the encoder's binary
    except ImportError:
        return None
    frames = render(tr, point, np.arange(0.0, until, 1.0 / VIDEO_FPS), overlay=True)
    with imageio.get_writer(
        path, fps=VIDEO_FPS, codec="libx264", macro_block_size=8, pixelformat="yuv420p"
    ) as w:
        for f in frames:
            w.append_data(f)
    return path
