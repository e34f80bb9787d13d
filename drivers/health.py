"""Counters of everything on the bus that was not a good frame of ours."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(slots=True)
class BusHealth:
    """Bad or surprising frames are counted here, never raised into the loop.

    last_*_id: arbitration id of the latest offender of each kind (-1: none yet).
    """

    frames_ok: int = 0
    unknown_id: int = 0
    wrong_dlc: int = 0
    out_of_range: int = 0
    error_frames: int = 0
    remote_frames: int = 0
    own_filtered: int = 0
    send_errors: int = 0
    receive_errors: int = 0
    last_unknown_id: int = -1
    last_wrong_dlc_id: int = -1
    last_out_of_range_id: int = -1
    last_out_of_range_signal: str = ""
    last_error: str = ""

    @property
    def frames_bad(self) -> int:
        return self.unknown_id + self.wrong_dlc + self.out_of_range + self.error_frames + self.remote_frames

    def as_dict(self) -> dict[str, int | str]:
        return asdict(self)

    def summary(self) -> str:
        """One line for logs and the CLI."""
        parts = [f"ok={self.frames_ok}"]
        for kind, last in (
            ("unknown_id", self.last_unknown_id),
            ("wrong_dlc", self.last_wrong_dlc_id),
            ("out_of_range", self.last_out_of_range_id),
        ):
            count = getattr(self, kind)
            if count:
                detail = f" (last {last:#x}{' ' + self.last_out_of_range_signal if kind == 'out_of_range' else ''})"
                parts.append(f"{kind}={count}{detail}")
        for kind in ("error_frames", "remote_frames", "send_errors", "receive_errors"):
            if getattr(self, kind):
                parts.append(f"{kind}={getattr(self, kind)}")
        return " ".join(parts)
