"""`ns-train nerfvo NAME`: nerfvo's own dataparser names pick a layout, and any other name (nerfstudio's
`nerfstudio-data`) is refused with the list of the names that work."""

from __future__ import annotations

import tomllib
import typing

import pytest

from conftest import REPO, run_command
from nerfvo_method.dataparser import NerfVODataParserConfig
from nerfvo_method.trainer import LayoutName, apply_layout


def test_another_dataparser_is_refused_with_the_names_that_work(tiny_sequence, tmp_path):
    result = run_command(["ns-train", "nerfvo", "nerfstudio-data", "--data", str(tiny_sequence), "--output-dir",
                          str(tmp_path)], cwd=tmp_path)
    said = result.stdout + result.stderr
    assert result.returncode != 0
    assert "nerfstudio-data" in said and "Traceback" not in said
    for name in ("nerfvo-data", "nerfvo-replica", "nerfvo-tum", "nerfvo-kitti", "nerfvo-images"):
        assert name in said
    assert not list(tmp_path.rglob("config.yml"))  # refused before a run folder exists


def test_the_names_are_the_registered_dataparsers():
    registered = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["entry-points"]
    assert set(typing.get_args(LayoutName)) == set(registered["nerfstudio.dataparser_configs"])


def test_a_name_sets_the_layout_and_a_second_different_layout_is_an_error():
    parser = NerfVODataParserConfig()
    apply_layout("nerfvo-7scenes", parser)
    assert parser.format == "7scenes"
    apply_layout("nerfvo-7scenes", parser)  # a saved config, resolved again
    apply_layout("nerfvo-data", parser)  # the default leaves a given format alone
    assert parser.format == "7scenes"
    with pytest.raises(SystemExit, match="given twice: 'nerfvo-tum' and .*format 7scenes"):
        apply_layout("nerfvo-tum", parser)


def test_the_name_parses_beside_the_dataparser_flags():
    import tyro
    from nerfstudio.configs.method_configs import AnnotatedBaseConfigUnion

    config = tyro.cli(AnnotatedBaseConfigUnion, args=[
        "nerfvo", "nerfvo-replica", "--data", "seq", "--pipeline.datamanager.dataparser.stride", "2"])
    assert config.layout == "nerfvo-replica"
    assert config.pipeline.datamanager.dataparser.stride == 2
