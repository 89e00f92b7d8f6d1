import pytest

from services.common.config import ConfigError, load_config


def test_shipped_config_loads_with_every_section():
    cfg = load_config()
    assert cfg.clock.dt == pytest.approx(0.001)
    assert cfg.bus.multicast_scouting is False
    assert len(cfg.robot.q_ready) == 7


def write(tmp_path, text):
    path = tmp_path / "a3cqp.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, message", [
    ("clock:\n  dt: 5.0\n", r"clock\.dt: 5\.0 is out of the allowed range \[0\.0001, 0\.01\]"),
    ("clock:\n  mode: fast\n", r"clock\.mode: 'fast' is not one of"),
    ("clock:\n  agent_decimation: 2.5\n", r"clock\.agent_decimation: expected an integer"),
    ("bus:\n  multicast_scouting: 1\n", r"bus\.multicast_scouting: expected true/false"),
    ("bus:\n  colour: red\n", r"bus: unknown field\(s\) \['colour'\]"),
    ("nonsense:\n  a: 1\n", r"unknown section\(s\) \['nonsense'\]"),
    ("robot:\n  tau_max: [1, 2, .nan]\n", r"robot\.tau_max\[2\]: must be finite"),
    ("clock: 3\n", r"clock: expected a mapping"),
    ("clock: [\n", r"not valid YAML"),
])
def test_bad_values_name_the_field(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message):
        load_config(write(tmp_path, text))


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "nope.yaml")


def test_overrides_and_environment(tmp_path, monkeypatch):
    path = write(tmp_path, "clock:\n  mode: realtime\n")
    monkeypatch.setenv("A3CQP_CONFIG", str(path))
    cfg = load_config(overrides={"clock": {"dt": 0.002}})
    assert cfg.clock.mode == "realtime" and cfg.clock.dt == 0.002
