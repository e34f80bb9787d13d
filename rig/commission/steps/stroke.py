"""stroke: both end stops, the usable stroke, the encoder zero at its centre and soft limits inside it."""

from __future__ import annotations

from rig.commission.session import CommissionError, Session
from rig.commission.steps.common import Plot, StepResult, fmt, move_to, move_to_stop, rounded, wide_limits
from rig.commission.steps.settings import Settings


def step_stroke(session: Session, settings: Settings) -> StepResult:
    config = session.config
    result = StepResult("stroke")
    stroke = config.plant.stroke_m
    travel = stroke * (1 + settings.stroke_tolerance)
    session.confirm(f"stroke: the piston moves at {settings.approach_speed_mps * 1e3:.0f} mm/s to the negative end "
                    f"stop, then to the positive one (at most {travel:.3f} m), then to the centre")
    negative, run_n = move_to_stop(session, "stroke", -1.0, settings, travel, "to-negative-stop")
    positive, run_p = move_to_stop(session, "stroke", +1.0, settings, travel, "to-positive-stop")
    usable = positive - negative
    if usable < settings.stroke_min * stroke:
        raise CommissionError(f"stroke: the encoder moved {usable * 1e3:.2f} mm between the end stops: the encoder does "
                              "not change (or the piston is blocked)")
    centre = 0.5 * (positive + negative)
    run_c = move_to(session, "stroke", settings, centre, settings.move_speed_mps, "to-centre",
                    limits=wide_limits(config))
    zero = config.calibration.encoder_zero_counts + int(round(centre / session.resolution_m))
    margin = max(settings.soft_limit_margin * usable, settings.soft_limit_margin_min_m)
    half = 0.5 * usable
    limits = [rounded(-(half - margin), 6), rounded(half - margin, 6)]
    result.logs += [str(r.log_path) for r in (run_n, run_p, run_c)]
    rows = [["negative stop (old zero)", fmt(negative * 1e3, "mm")], ["positive stop (old zero)", fmt(positive * 1e3, "mm")],
            ["usable stroke", fmt(usable * 1e3, "mm") + f" (plant.stroke_m {stroke * 1e3:g} mm)"],
            ["encoder zero (centre)", f"{zero} counts"], ["proposed soft limits", f"[{limits[0]:+.4f}, {limits[1]:+.4f}] m"]]
    result.tables.append(("stroke", ["quantity", "value"], rows))
    for label, r in (("to negative stop", run_n), ("to positive stop", run_p), ("to centre", run_c)):
        result.plots.append(Plot(f"stroke: {label}", "t [s]", "x [mm] (old zero)",
                                 [("position", r.columns["t_s"], r.columns["position_m"] * 1e3, "-")]))
    measured_stroke = rounded(usable, 4) if abs(usable - stroke) > settings.stroke_update * stroke else stroke
    result.overlay = {"calibration": {"encoder_zero_counts": zero}, "safety": {"soft_limits_m": limits},
                      "plant": {"stroke_m": measured_stroke}}
    result.measurements = {"negative_stop_m": negative, "positive_stop_m": positive, "usable_stroke_m": usable,
                           "centre_old_zero_m": centre, "margin_m": margin}
    return result
