"""What the plots write, for the tests of evjax.plotting and of the commands that call it."""

#: The figures evjax.plotting.plot_trajectory writes for one run (typed here).
SINGLE_PNGS = {
    "path.png",
    "velocity.png",
    "yaw_rate_steer.png",
    "acceleration.png",
    "slip_ratio.png",
    "slip_angle.png",
    "Fx.png",
    "Fy.png",
    "Fz.png",
    "torque.png",
    "wheel_speed.png",
    "mu.png",
}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def is_png(path):
    with open(path, "rb") as fh:
        return fh.read(8) == PNG_MAGIC
