"""Config: every user mistake stops with one line naming the key."""

from pathlib import Path

import pytest

from rig.config import ConfigError, config_to_yaml, load_config

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def error_of(overrides: list[str], path: Path | None = None) -> str:
    with pytest.raises(ConfigError) as info:
        load_config(path, overrides)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_paper_config_loads_with_the_paper_values() -> None:
    config = load_config(CONFIGS / "paper.yaml")
    assert config.plant.mass_kg == 10.0
    assert config.plant.bore_m == 0.032
    assert config.controller.name == "eq16"
    assert config.controller.poles == [-15, -15, -15]
    assert config.trajectory.kind == "cosine"
    assert config.loop.period_s == 0.001


def test_overrides_reach_nested_keys() -> None:
    config = load_config(CONFIGS / "paper.yaml", ["controller.name=fl19", "plant.friction.coulomb_n=20"])
    assert config.controller.name == "fl19"
    assert config.plant.friction.coulomb_n == 20.0


@pytest.mark.parametrize(
    ("override", "key", "why"),
    [
        ("plant.mass=3", "plant.mass", "unknown key (did you mean plant.mass_kg?)"),
        ("plant.friction.coulom_n=3", "plant.friction.coulom_n", "did you mean plant.friction.coulomb_n"),
        ("plant.mass_kg=-1", "plant.mass_kg", "greater than or equal to 0.01"),
        ("plant.mass_kg=10kg", "plant.mass_kg", "plain number"),
        ("plant.stroke_m=abc", "plant.stroke_m", "valid number"),
        ("safety.soft_limits_m=[-0.6,0.4]", "safety.soft_limits_m", "outside the cylinder"),
        ("controller.poles=[-1,2,-3]", "controller.poles", "negative"),
        ("plant.supply_pa=0.5e5", "plant.supply_pa", "exceed exhaust_pa"),
        ("emulator.plant.mass_kg=0", "emulator.plant.mass_kg", "greater than or equal to 0.01"),
        ("emulator.plant.colour=red", "emulator.plant.colour", "unknown key"),
        ("trajectory.kind=spiral", "trajectory.kind", "'cosine'"),
        ("loop.sensor_wait_s=0.001", "loop.sensor_wait_s", "shorter than period_s"),
        ("loop.period_s=0.0005", "loop.sensor_wait_s", "shorter than period_s (500 us)"),
        ("loop.realtime.spin_s=0.0006", "loop.realtime.spin_s", "RT throttle"),
    ],
)
def test_bad_values_name_the_key(override: str, key: str, why: str) -> None:
    message = error_of([override])
    assert message.startswith(f"{key}:"), message
    assert why in message


def test_override_without_equals_is_refused() -> None:
    assert "KEY=VALUE" in error_of(["controller.name"])


def test_missing_file_and_bad_yaml(tmp_path: Path) -> None:
    assert "cannot read" in error_of([], tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("plant: [unclosed\n")
    assert "not valid YAML" in error_of([], bad)


def test_true_plant_takes_emulator_overrides() -> None:
    config = load_config(CONFIGS / "paper.yaml", ["emulator.plant.friction.static_n=45", "emulator.plant.mass_kg=12"])
    true = config.true_plant()
    assert true.friction.static_n == 45 and true.mass_kg == 12
    assert config.plant.friction.static_n == 0 and config.plant.mass_kg == 10


def test_resolved_yaml_round_trips(tmp_path: Path) -> None:
    config = load_config(CONFIGS / "paper.yaml", ["controller.name=eq19"])
    out = tmp_path / "resolved.yaml"
    out.write_text(config_to_yaml(config))
    assert load_config(out) == config


def test_can_section_passes_python_can_keywords_through() -> None:
    config = load_config(None, ["can.interface=virtual", "can.channel=rig", "can.receive_own_messages=true"])
    kwargs = config.can.bus_kwargs()
    assert kwargs == {"interface": "virtual", "channel": "rig", "bitrate": 1_000_000, "receive_own_messages": True}



@pytest.mark.parametrize("supply_pa, high_pa", [(6.0e5, 8.0e5), (10.0e5, 12.0e5), (2.0e5, 4.0e5)])
def test_pressure_range_follows_the_supply_unless_set(tmp_path: Path, supply_pa: float, high_pa: float) -> None:
    # A fixed 8 bar tripped a 10 bar rig's full chamber and refused a 2 bar rig's config (ordinary bound 3 x supply).
    config = load_config(CONFIGS / "paper.yaml", [f"plant.supply_pa={supply_pa}"])
    assert config.safety.pressure_range_pa == pytest.approx((0.3e5, high_pa))
    resolved = tmp_path / "resolved.yaml"   # as every log carries it
    resolved.write_text(config_to_yaml(config))
    assert load_config(resolved).safety.pressure_range_pa == config.safety.pressure_range_pa
    chosen = load_config(CONFIGS / "paper.yaml", [f"plant.supply_pa={supply_pa}", "safety.pressure_range_pa=[0.5e5,3.5e5]"])
    assert chosen.safety.pressure_range_pa == (0.5e5, 3.5e5)


def test_estimator_too_fast_for_the_loop_names_both_keys() -> None:
    from rig.build import estimator_params

    with pytest.raises(ConfigError, match=r"^estimator.bandwidth_rad_s: 150 rad/s must be below 1 / loop.period_s = 100"):
        estimator_params(load_config(CONFIGS / "paper.yaml", ["loop.period_s=0.01"]))


def test_segments_count_towards_the_run_length_limits() -> None:
    # The checks read trajectory.duration_s (2 s by default) and let a segments run of 1e9 s go on until killed.
    segments = "trajectory.segments=[{kind: point_to_point, start_m: -0.5, end_m: 0.2, duration_s: %g}, {kind: hold, duration_s: 1}]"
    assert "trajectory.segments: 1e+09 s (with hold_s) is longer than a run may be" in error_of(
        ["trajectory.kind=segments", segments % 1e9])
    assert "more than the 4e+06 a run may hold in memory" in error_of(["trajectory.kind=segments", segments % 5000])
    config = load_config(CONFIGS / "paper.yaml", ["trajectory.kind=segments", segments % 2.5])
    assert config.trajectory.length_s() == 3.5


@pytest.mark.parametrize("limit", ["max_velocity_mps", "max_acceleration_mps2", "max_jerk_mps3"])
def test_approach_limits_too_small_for_any_run_are_refused(limit: str) -> None:
    # trajectory.approach.max_velocity_mps=1e-300 was accepted: the run approached at 1e-300 m/s for ever
    # (340 000 cycles in 4 min before the checker's SIGINT), never tracking, its records filling the memory.
    paper = CONFIGS / "paper.yaml"
    message = error_of([f"trajectory.approach.{limit}=1e-300"], paper)
    assert message.startswith("trajectory.approach: a move across the stroke (1 m) at ")
    assert "raise these limits" in message
    assert load_config(paper, [f"trajectory.approach.{limit}=1e-300", "trajectory.approach.enabled=false"])
    assert load_config(paper, [f"trajectory.approach.{limit}=1e-3"])   # slow but bounded: still a run


def test_the_true_plant_keeps_the_rigs_valve_layout() -> None:
    # It was an internal error in the first cycle (the plant wants two setpoints, the five-port law sends one).
    assert error_of(["emulator.plant.valve.layout=two_three_port"]).startswith(
        "emulator.plant.valve.layout: two_three_port differs from plant.valve.layout (five_port)")
    load_config(CONFIGS / "paper.yaml", ["emulator.plant.valve.layout=five_port"])
