"""The robot description: the shipped robot is the paper's, and every kind of bad file is refused
with one message naming the file, the key and what was expected."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from omnilab.errors import ConfigError
from omnilab.robot import load_robot, parse_override, robot_path
from omnilab.schema import read_toml

DEFAULT = robot_path("default")


def write_variant(tmp_path: Path, edit: str) -> Path:
    """The default robot file with one line replaced or appended (`old => new` or plain text)."""
    text = DEFAULT.read_text()
    if "=>" in edit:
        old, new = (part.strip() for part in edit.split("=>", 1))
        assert old in text, f"test setup: {old!r} not in default.toml"
        text = text.replace(old, new, 1)
    else:
        text += "\n" + edit + "\n"
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


def test_default_robot_is_the_papers_three_wheels_at_120_degrees(robot):
    angles = [w.mount_angle_deg for w in robot.wheels.wheel]
    assert angles == [60.0, 180.0, 300.0]
    # Tangent drive directions: (-sin t, cos t) for t = 60, 180, 300 deg (PAPER.md section 5).
    for wheel, t in zip(robot.wheels.wheel, angles, strict=True):
        dx, dy = wheel.drive_direction
        assert dx == pytest.approx(-math.sin(math.radians(t)), abs=1e-12)
        assert dy == pytest.approx(math.cos(math.radians(t)), abs=1e-12)
    assert robot.rates.servo_period_s == 0.001
    assert robot.rates.ticks(robot.rates.kinematics_period_s) == 10
    assert robot.rates.ticks(robot.rates.report_period_s) == 200
    assert len(robot.sonar.transducer) == 8


def test_default_robot_sonar_ring_and_listen_window(robot):
    # Eight transducers at 45 deg spacing on the chassis edge, pointing outwards.
    for i, tr in enumerate(robot.sonar.transducer):
        assert tr.angle_deg == pytest.approx(45.0 * i)
        assert math.hypot(tr.x_m, tr.y_m) == pytest.approx(robot.body.radius_m, abs=1e-3)
        assert math.atan2(tr.y_m, tr.x_m) % (2 * math.pi) == pytest.approx(
            math.radians(45.0 * i), abs=1e-3
        )
    # 2 r / c at 5 m and 343 m/s: 29.15 ms (DESIGN.md: "about 29 ms at 5 m").
    assert robot.sonar.listen_window_s == pytest.approx(2 * 5.0 / 343.0)
    # Opposite pairs fire together; every transducer exactly once per cycle.
    groups = robot.sonar.firing_groups
    assert sorted(i for g in groups for i in g) == list(range(8))
    for group in groups:
        assert len(group) == 2 and abs(group[0] - group[1]) == 4


def test_default_encoder_resolution(robot):
    # 2000 counts per motor revolution through a 20:1 gear: 40000 counts per wheel turn.
    assert robot.encoder_counts_per_wheel_rev == 40000


def test_body_inertia_defaults_to_a_uniform_disk(robot):
    assert robot.body.inertia_kg_m2 == pytest.approx(0.5 * 20.0 * 0.25**2)


@pytest.mark.parametrize(
    ("edit", "key", "expected"),
    [
        (
            'mass_kg = 20.0 => mass_kg = "heavy"',
            "body.mass_kg",
            "expected a number, got string 'heavy'",
        ),
        ("mass_kg = 20.0 => mass_kg = -3", "body.mass_kg", "must be at least 0.1 kg, got -3.0"),
        ("mass_kg = 20.0 => mass_kg = true", "body.mass_kg", "expected a number, got boolean true"),
        (
            "radius_m = 0.25 => radius_m = 0.25\nradius_in = 3",
            "body.radius_in",
            "unknown key 'radius_in'",
        ),
        (
            "encoder_counts_per_rev = 2000 => encoder_counts_per_rev = 2000.5",
            "wheels.encoder_counts_per_rev",
            "expected an integer, got float 2000.5",
        ),
        (
            "max_speed_m_s = 0.8 => max_speed_m_s = 0.1",
            "limits.default_speed_m_s",
            "0.3 exceeds its maximum 0.1",
        ),
        ("resistance_ohm = 2.0 =>", "motor.resistance_ohm", "missing; expected a number"),
        (
            "firing_groups = [[0, 4], [2, 6], [1, 5], [3, 7]] => firing_groups = [[0, 4], [4, 6]]",
            "sonar.firing_groups[1][0]",
            "transducer 4 fires twice",
        ),
        (
            "firing_groups = [[0, 4], [2, 6], [1, 5], [3, 7]] => firing_groups = [[0, 8]]",
            "sonar.firing_groups[0][1]",
            "no transducer 8 (there are 8)",
        ),
        (
            "kinematics_period_s = 0.010 => kinematics_period_s = 0.0105",
            "rates.kinematics_period_s",
            "must be a whole multiple of servo_period_s",
        ),
        (
            "ipc1_phase_s = 0.0003 => ipc1_phase_s = 0.001",
            "rates.ipc1_phase_s",
            "must be less than the host's tick (0.001 s)",
        ),
        (
            'world = "tcp/127.0.0.1:7450" => world = "localhost"',
            "network.world",
            "expected a Zenoh endpoint",
        ),
        ('robot_id = "omni1" => robot_id = "a/b"', "network.robot_id", "without '/'"),
        (
            "min_range_m = 0.15 => min_range_m = 6.0",
            "sonar.min_range_m",
            "must be below max_range_m",
        ),
        (
            "distance_m = 0.20        # l1 => distance_m = 0.9",
            "wheels.wheel[0].distance_m",
            "far outside the body",
        ),
        ('name = "w2" => name = "w1"', "wheels.wheel[1].name", "duplicate wheel name 'w1'"),
    ],
)
def test_every_validation_error_names_file_key_and_expectation(tmp_path, edit, key, expected):
    path = write_variant(tmp_path, edit)
    with pytest.raises(ConfigError) as info:
        load_robot(path)
    message = str(info.value)
    assert message.startswith(str(path)), message
    assert f"key '{key}'" in message, message
    assert expected in message, message
    assert info.value.key == key
    assert info.value.exit_code == 2


def test_too_few_wheels_is_refused(tmp_path):
    data = DEFAULT.read_text()
    # Drop the third wheel table: a base with two omni wheels is not holonomic.
    head, _sep, rest = data.partition('[[wheels.wheel]]\nname = "w3"')
    rest = rest.split("\n[motor]", 1)[1]
    path = tmp_path / "two.toml"
    path.write_text(head + "\n[motor]" + rest)
    with pytest.raises(ConfigError, match=r"key 'wheels.wheel': a holonomic base needs at least 3"):
        load_robot(path)


def test_wrong_table_shape_and_bad_toml(tmp_path):
    text = DEFAULT.read_text()
    text = text.replace('name = "omni3-paper"', 'name = "omni3-paper"\nbody = 3', 1)
    text = text.replace("[body]\nmass_kg = 20.0\nradius_m = 0.25          # round chassis", "", 1)
    path = tmp_path / "robot.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match="key 'body': expected a table"):
        load_robot(path)
    broken = tmp_path / "broken.toml"
    broken.write_text("name = \n")
    with pytest.raises(ConfigError, match=r"broken.toml: not valid TOML"):
        load_robot(broken)
    with pytest.raises(ConfigError, match="file not found"):
        load_robot(tmp_path / "missing.toml")


def test_overrides_apply_before_validation_and_name_the_key():
    robot = load_robot(None, ["limits.max_speed_m_s=0.5", 'network.robot_id="r2"'])
    assert robot.limits.max_speed_m_s == 0.5
    assert robot.network.robot_id == "r2"
    with pytest.raises(ConfigError, match=r"key 'limits\.max_speed_m_s': must be at least 0\.01"):
        load_robot(None, ["limits.max_speed_m_s=0"])
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        parse_override("limits.max_speed_m_s")


def test_override_values_are_read_as_toml_or_as_plain_strings():
    assert parse_override("a.b=3") == {"a": {"b": 3}}
    assert parse_override("a=[1, 2]") == {"a": [1, 2]}
    assert parse_override("n.world=tcp/127.0.0.1:9") == {"n": {"world": "tcp/127.0.0.1:9"}}


def test_the_description_is_frozen(robot):
    with pytest.raises(AttributeError):
        robot.body.mass_kg = 1.0  # type: ignore[misc]


def test_shipped_robot_file_is_plain_toml():
    data = read_toml(DEFAULT)
    assert data["name"] == "omni3-paper"


def test_robot_command_validates_the_servo_model_params_too(capsys):
    from omnilab_app.cli import main

    assert main(["robot"]) == 0
    assert "valid" in capsys.readouterr().out
    assert main(["robot", "--set", "servo.params.kp=-1"]) == 2
    err = capsys.readouterr().err
    assert "servo.params.kp" in err
    assert main(["robot", "--set", 'servo.controller="nonesuch"']) == 2
    err = capsys.readouterr().err
    assert "servo.controller" in err and "pid" in err


def test_motor_protection_must_be_below_the_amplifier_current_limit() -> None:
    # The amplifier clamps the current at motor.current_limit_a (6 A): overload protection at
    # 6 A or more could never see its current, so a blocked rotor would never trip.
    with pytest.raises(ConfigError) as info:
        load_robot(None, ["overload.current_limit_a=6.0"])
    assert "overload.current_limit_a" in str(info.value)
    assert "motor.current_limit_a" in str(info.value)
    assert load_robot(None, ["overload.current_limit_a=5.9"]).overload.current_limit_a == 5.9
