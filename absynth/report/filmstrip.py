"""A filmstrip of one reach, rendered by MuJoCo offscreen, with the cuff forces as arrows."""

import os

import numpy as np


def renderer_available():
    """Whether MuJoCo can render offscreen here (MUJOCO_GL=egl or osmesa, with its library)."""
    return os.environ.get("MUJOCO_GL") in ("egl", "osmesa")


def add_to(rep, tr, manifest, point=0, frames=5):
    if not renderer_available():
        rep.notes.append(
            "no filmstrip: MuJoCo has no offscreen renderer here (set MUJOCO_GL=egl "
            "or MUJOCO_GL=osmesa with libEGL or libOSMesa installed)"
        )
        return
    try:
        images, arrows = render_strip(tr, point, frames)
    except Exception as e:  # noqa: BLE001 - a renderer that fails is reported, not fatal
        rep.notes.append(f"no filmstrip: the renderer failed ({type(e).__name__}: {e})")
        return
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        1, len(images), figsize=(2.3 * len(images), 2.5), constrained_layout=True
    )
    for ax, img, frame_arrows, t in zip(
        axes, images, arrows, np.linspace(0, 1, len(images)), strict=True
    ):
        ax.imshow(img)
        for (x0, y0), (x1, y1) in frame_arrows:
            ax.annotate(
                "",
                xy=(x1, y1),
                xytext=(x0, y0),
                arrowprops={"arrowstyle": "->", "color": "orange", "lw": 1.5},
            )
        ax.set_title(f"{100 * t:.0f} % of the reach")
        ax.axis("off")
    fig.suptitle(str(tr["condition"].values[point]))
    rep.add(
        "filmstrip",
        "filmstrip",
        fig,
        "Key frames of one reach: the arm (skin), ABLE (grey), "
        "the cuff forces the exo applies (orange arrows, 5 cm per N).",
    )


def render_strip(tr, point=0, frames=5, size=(360, 320)):
    """Key frames of one reach, rendered by MuJoCo, with the cuff forces' arrows projected.

    Returns:
      ``(images, arrows)``: a list of (H, W, 3) frames and, per frame, the
      (start, end) pixel coordinates of each cuff force arrow (5 cm per N).
    """
    import mujoco

    from absynth.sim import plant as plant_lib

    m = plant_lib.compose()
    lay = plant_lib.Layout.of(m)
    d = mujoco.MjData(m)
    t = tr["time"].values
    window = float(tr["reach_window"].values[point]) if "reach_window" in tr else t[-1]
    picks = np.searchsorted(t, np.linspace(0.0, min(window, t[-1]), frames))
    cam = mujoco.MjvCamera()
    cam.lookat[:] = [0.2, -0.05, -0.22]
    cam.distance, cam.azimuth, cam.elevation = 1.1, 200.0, -25.0
    height, width = size
    images, arrows = [], []
    with mujoco.Renderer(m, height, width) as renderer:
        for i in picks:
            d.qpos[lay.exo_qpos] = tr["q"].values[point, i]
            d.qpos[lay.arm_qpos] = tr["arm_q"].values[point, i]
            mujoco.mj_kinematics(m, d)
            renderer.update_scene(d, camera=cam)
            frame_arrows = []
            for site, key in (
                ("arm_cuff_upper", "cuff_force_upper"),
                ("arm_cuff_wrist", "cuff_force_wrist"),
            ):
                start = d.site_xpos[lay.site[site]]
                end = start + 0.05 * tr[key].values[point, i]
                frame_arrows.append(
                    (
                        project(renderer.scene.camera[0], start, width, height),
                        project(renderer.scene.camera[0], end, width, height),
                    )
                )
            images.append(renderer.render().copy())
            arrows.append(frame_arrows)
    return images, arrows


def project(glcam, point, width, height):
    """Pixel (column, row) of a world point in a MuJoCo OpenGL camera's image."""
    pos, forward, up = (np.asarray(v, float) for v in (glcam.pos, glcam.forward, glcam.up))
    right = np.cross(forward, up)
    rel = np.asarray(point, float) - pos
    xc, yc, zc = rel @ right, rel @ up, rel @ forward
    near = glcam.frustum_near
    x_near, y_near = near * xc / zc, near * yc / zc
    half = glcam.frustum_width  # 0: the renderer takes it from the aspect ratio, as here
    if half == 0:
        half = 0.5 * (width / height) * (glcam.frustum_top - glcam.frustum_bottom)
    u = (x_near - (glcam.frustum_center - half)) / (2 * half)
    v = (y_near - glcam.frustum_bottom) / (glcam.frustum_top - glcam.frustum_bottom)
    return u * width, (1.0 - v) * height
