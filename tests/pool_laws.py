"""Controllers of one's own for tests/test_compare_pool.py, in a module a pool's worker imports."""

from __future__ import annotations


class Proportional:
    """A proportional speed controller (a law of one's own, picklable)."""

    name = "proportional"

    def __init__(self, kp_nm_s_per_rad: float) -> None:
        self.kp_nm_s_per_rad = kp_nm_s_per_rad

    def reset(self, speed_ref_rad_s: float) -> None:
        pass

    def update(self, speed_ref_rad_s: float, speed_rad_s: float) -> float:
        return self.kp_nm_s_per_rad * (speed_ref_rad_s - speed_rad_s)


class UnpicklableInWorker(Proportional):
    """Pickled here, but its unpickling raises: in a pool's worker its task fails before its run starts."""

    name = "broken"

    def __setstate__(self, state: dict) -> None:
        raise RuntimeError("this controller cannot be unpickled")
