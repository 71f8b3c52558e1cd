"""The settings model (mvhmr_logs/settings/): flags made from the fields, defaults ← TOML ← flags in one
function, one check per setting with a one-line error naming its flag, and ``config --dump``'s template."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mvhmr_logs.cli import app
from mvhmr_logs.config import LossWeights, TTAConfig, tta_defaults
from mvhmr_logs.errors import ConfigError
from mvhmr_logs.settings import ProcessOptions, dump_template, load_options
from mvhmr_logs.settings.fields import settings_of
from mvhmr_logs.settings.template import TTA_HELP

REC = Path("capture.mcap")
runner = CliRunner()
# every flag process had before its flags were made from the fields (tests/, tools/ and users call them)
OLD_FLAGS = (
    "--out", "-o", "--config", "--mode", "--cameras", "--start", "--end", "--every", "--min-views", "--steps",
    "--backbone", "--checkpoint", "--component", "--preset", "--detector", "--detector-weights",
    "--models-dir", "--max-people", "--subject-height", "--flip-test", "--no-flip-test", "--body-model",
    "--smpl-model", "--device", "--batch-frames", "--rrd-images", "--rrd-every", "--overwrite", "--quiet",
    "--workers", "--executor", "--ray-address", "--worker-threads", "--export",
)


def _fields_but(options: ProcessOptions, *skip: str) -> dict:
    return {f.name: getattr(options, f.name) for f in dataclasses.fields(options) if f.name not in skip}


def test_the_dumped_template_loads_as_the_defaults(tmp_path) -> None:
    path = tmp_path / "settings.toml"
    path.write_text(dump_template())
    loaded, defaults = load_options(REC, {}, path), load_options(REC, {})
    assert _fields_but(loaded, "config_file") == _fields_but(defaults, "config_file")
    assert loaded.config() == defaults.config()  # a resume sees the same configuration
    assert loaded.tta_config == defaults.tta_config == tta_defaults("blazepose-fit")
    assert loaded.config_file == path


def test_a_changed_key_of_the_template_is_honoured(tmp_path) -> None:
    text = dump_template()
    text = text.replace("\nevery = 1\n", "\nevery = 3\n")
    text = text.replace('\nmode = "auto"\n', '\nmode = "calibrated"\n')
    text = text.replace("# cameras = [", "cameras = [")
    text = text.replace("# steps = 200  #", "steps = 50  #")  # [tta]'s: [process]'s has no note
    text = text.replace("# virtual_2d = 100.0", "virtual_2d = 0.0")
    path = tmp_path / "settings.toml"
    path.write_text(text)
    options = load_options(REC, {}, path)
    assert (options.every, options.mode, options.cameras) == (3, "calibrated", ("cam01", "cam02"))
    assert options.tta == {"steps": 50, "weights": {"virtual_2d": 0.0}}
    assert options.tta_config.steps == 50 and options.tta_config.weights.virtual_2d == 0.0
    assert options.tta_config.weights.kp == tta_defaults("blazepose-fit").weights.kp
    flagged = load_options(REC, {"every": 2, "steps": 7}, path)  # flags win
    assert flagged.every == 2 and flagged.tta_config.steps == 7


def test_an_unknown_key_is_a_one_line_error(tmp_path) -> None:
    path = tmp_path / "settings.toml"
    path.write_text(dump_template().replace("\nevery = 1\n", "\nevry = 1\n"))
    with pytest.raises(ConfigError, match=r"settings.toml: unknown setting 'evry'") as error:
        load_options(REC, {}, path)
    assert "\n" not in str(error.value)
    path.write_text("every = 2\n[process]\nevery = 3\n")
    with pytest.raises(ConfigError, match="'every' is set twice"):
        load_options(REC, {}, path)


def test_config_dump_writes_the_template(tmp_path) -> None:
    shown = runner.invoke(app, ["config", "--dump"])
    assert shown.exit_code == 0 and shown.output == dump_template()
    target = tmp_path / "mine.toml"
    written = runner.invoke(app, ["config", "--dump", "-o", str(target)])
    assert written.exit_code == 0 and target.read_text() == dump_template()
    assert runner.invoke(app, ["config"]).exit_code != 0


def test_the_template_names_every_setting() -> None:
    text = dump_template()
    for name, meta in settings_of(ProcessOptions).items():
        assert meta.help in text, name
    for f in [*dataclasses.fields(TTAConfig), *dataclasses.fields(LossWeights)]:
        assert f"# {f.name} = " in text or f.name == "weights", f.name
    assert set(TTA_HELP) == {f.name for f in dataclasses.fields(TTAConfig)} - {"weights"}


@pytest.mark.parametrize("flags, needle", [
    ({"every": 0}, "--every must be at least 1, got 0"),
    ({"min_views": 0}, "--min-views must be at least 1"),
    ({"steps": 0}, "--steps must be at least 1"),
    ({"max_people": 0}, "--max-people must be at least 1"),
    ({"batch_frames": -1}, "--batch-frames must be at least 1"),
    ({"rrd_every": 0}, "--rrd-every must be at least 1"),
    ({"workers": 0}, "--workers must be at least 1"),
    ({"worker_threads": 0}, "--worker-threads must be at least 1"),
    ({"mode": "calibratd"}, "--mode must be one of auto, calibrated, calibration-free, self-calibrated"),
    ({"rrd_images": "huge"}, "--rrd-images must be one of none, thumb, full, not 'huge'"),
    ({"executor": "slurm"}, "--executor must be one of processes, ray"),
    ({"preset": "papers"}, "--preset must be one of paper, not 'papers'"),
    ({"component": "tokens"}, "--component must be one of learned_token"),
    ({"start_s": float("nan")}, "--start must be a finite number, got nan"),
    ({"end_s": float("inf")}, "--end must be a finite number, got inf"),
    ({"subject_height_m": 172.0}, r"--subject-height is in metres \(0.5 to 2.5\), got 172.0"),
    ({"flip_test": True, "detector": "log"}, "--flip-test is for BlazePose's landmarks, not --detector log"),
    ({"backbone": "hmr3"}, "no TTA defaults for backbone 'hmr3'"),
])
def test_each_bad_value_is_a_one_line_error_naming_its_flag(flags, needle) -> None:
    with pytest.raises(ConfigError, match=needle) as error:
        load_options(REC, flags)
    assert "\n" not in str(error.value)


@pytest.mark.parametrize("text, needle", [
    ('every = "3"\n', r"--every must be an integer, got '3' \(key 'every'\)"),
    ("quiet = 1\n", r"--quiet must be true or false, got 1 \(key 'quiet'\)"),
    ("min-views = 0\n", r"--min-views must be at least 1, got 0 \(key 'min_views'\)"),
    ("keep_parts = 2\n", r"--keep-parts must be true or false, got 2 \(key 'keep_parts'\)"),
    ("checkpoint = 3\n", "--checkpoint must be a path, got 3"),
    ("[process]\nsubject_height = 0.1\n", "--subject-height is in metres"),
    ("process = 3\n", r"\[process\] must be a table"),
    ("[tta]\nsteps = 0\n", "TTA setting 'steps' must be > 0"),
    ("[tta]\nlandmark_min_steps = -1\n", "TTA setting 'landmark_min_steps' must be a finite number >= 0"),
])
def test_a_bad_value_in_the_file_names_the_file_and_its_key(tmp_path, text, needle) -> None:
    path = tmp_path / "run.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=needle) as error:
        load_options(REC, {}, path)
    message = str(error.value)
    assert message.startswith(f"{path}: ") and "\n" not in message


def test_a_bad_flag_beside_a_good_file_is_the_flags(tmp_path) -> None:
    path = tmp_path / "run.toml"
    path.write_text("every = 2\n")
    with pytest.raises(ConfigError) as error:
        load_options(REC, {"min_views": 0}, path)
    assert str(error.value) == "--min-views must be at least 1, got 0"


def test_steps_are_resolved_once_flag_then_table_then_the_backbone() -> None:
    assert load_options(REC, {}).tta_config.steps == tta_defaults("blazepose-fit").steps == 200
    table = ProcessOptions(input=REC, tta={"steps": 40})
    assert table.tta_config.steps == 40 and table.steps is None
    both = ProcessOptions(input=REC, steps=9, tta={"steps": 40})
    assert both.tta_config.steps == 9
    # the landmark calibration's first fit: at least landmark_min_steps, the run's own when more
    assert both.tta_config.landmark_min_steps == 100 and both.tta_config.landmark_fit_steps() == 100
    assert ProcessOptions(input=REC, steps=300).tta_config.landmark_fit_steps() == 300
    lower = ProcessOptions(input=REC, steps=9, tta={"landmark_min_steps": 20})
    assert lower.tta_config.landmark_fit_steps() == 20
    # replace() resolves again (the distributed runner replaces the device and the paths)
    assert dataclasses.replace(both, steps=11).tta_config.steps == 11


def test_process_help_lists_every_setting_with_its_help_and_every_old_flag() -> None:
    helptext = runner.invoke(app, ["process", "--help"], env={"COLUMNS": "400"}).output
    for flag in OLD_FLAGS:
        assert flag in helptext, flag
    for name, meta in settings_of(ProcessOptions).items():
        assert meta.long_flag is not None and meta.long_flag in helptext, name
        assert meta.help.removesuffix(".")[:40] in helptext, name
        for choice in meta.choices or ():
            assert choice in meta.help, (name, choice)  # the help lists what the check allows


def test_process_hands_the_flags_given_to_load_options(tmp_path, monkeypatch) -> None:
    import mvhmr_logs.settings as settings

    seen = []

    def load_and_stop(*args):  # the run itself is not this test's (nor are its models loaded)
        seen.append(load_options(*args))
        raise ConfigError("stop here")

    monkeypatch.setattr(settings, "load_options", load_and_stop)
    config = tmp_path / "run.toml"
    config.write_text('every = 5\nbatch_frames = 4\nrrd_images = "none"\n')
    args = ["process", str(REC), "-o", str(tmp_path / "out"), "--config", str(config), "--cameras", "a,b",
            "--start", "1.5", "--every", "2", "--no-flip-test", "--subject-height", "1.7", "--mode",
            "self-calibrated", "--quiet", "--keep-parts"]
    result = runner.invoke(app, args)
    assert str(result.exception) == "stop here", result.output
    (options,) = seen
    assert (options.cameras, options.start_s, options.every, options.flip_test) == (("a", "b"), 1.5, 2, False)
    assert (options.subject_height_m, options.mode, options.quiet, options.keep_parts) == (
        1.7, "self-calibrated", True, True)
    assert (options.batch_frames, options.rrd_images, options.out_dir) == (4, "none", tmp_path / "out")
    assert options.overwrite is False and options.config_file == config  # not given: the default
