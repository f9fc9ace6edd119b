"""A loaded run is re-rooted only where its config.yml was read from another folder than the one it was written in."""

from __future__ import annotations

from pathlib import Path

import yaml

from nerfstudio.engine.trainer import TrainerConfig

from nerfvo_method.run_location import config_on_command_line, loaded_from_elsewhere


def _saved(folder: Path, timestamp: str) -> TrainerConfig:
    config = TrainerConfig(method_name="nerfvo", experiment_name="room", timestamp=timestamp)
    folder.mkdir(parents=True)
    (folder / "config.yml").write_text(yaml.dump(config), "utf8")
    return config


def test_the_command_lines_config_in_both_spellings():
    assert config_on_command_line(["tsdf", "--load-config", "a/config.yml", "--x"]) == Path("a/config.yml")
    assert config_on_command_line(["--load-config=b/config.yml"]) == Path("b/config.yml")
    assert config_on_command_line(["--data", "seq"]) is None


def test_a_moved_run_is_found_where_its_config_lies_and_a_new_run_is_not(tmp_path):
    stored = tmp_path / "outputs" / "room" / "nerfvo" / "t1"
    config = _saved(tmp_path / "moved", "t1")
    argv = ["--load-config", str(tmp_path / "moved" / "config.yml")]
    assert loaded_from_elsewhere(config, stored, argv) == (tmp_path / "moved").resolve()
    assert loaded_from_elsewhere(config, tmp_path / "moved", argv) is None  # where it was written
    fresh = TrainerConfig(method_name="nerfvo", experiment_name="room", timestamp="t2")  # ns-train --load-config
    assert loaded_from_elsewhere(fresh, stored, argv) is None
    assert loaded_from_elsewhere(config, stored, ["--load-config", str(tmp_path / "none.yml")]) is None
