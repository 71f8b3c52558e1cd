"""``--preset paper`` (the paper's own configuration) and ``--component`` / ``[tta] component`` (what the
backbone optimises): the settings they give, their precedence, and their one-line errors."""

from __future__ import annotations

from pathlib import Path

import pytest
from ckpt_files import write_checkpoints
from pipeline_scene import write_scene

from mvhmr_logs.config import COMPONENTS, paper_tta, resolve_tta, tta_defaults
from mvhmr_logs.errors import ConfigError
from mvhmr_logs.eval.fake_smpl import write_fake_smpl
from mvhmr_logs.settings import ProcessOptions, load_options

# The supplementary's "Hyper-parameters for each model" (tab:Hyper-parameters), per column:
# η, λ_reg_orient, λ_con_{orient,pose,betas}, λ_con_vertice; the rows shared by all columns below.
PAPER_TABLE = {
    "camerahmr": (6e-2, 3e1, 5e0, 3e-1),
    "hmr2": (1e-1, 1e1, 5e0, 3e-1),
    "tokenhmr": (6e-2, 1e1, 1e0, 1.5e-1),
}
PAPER_SHARED = dict(
    kp=3e-1, ana=3e-1, reg_pose=1e-1, reg_betas=2e-2, reg_vertice=1e-2,
    virtual_orient=3e2, virtual_pose=1e1, virtual_vertice=1e-1, virtual_betas=1e0,
)


@pytest.mark.parametrize("backbone", [*PAPER_TABLE, "blazepose-fit"])
def test_the_paper_preset_is_the_papers_column_without_our_additions(backbone) -> None:
    c = paper_tta(backbone)
    lr, reg_orient, con, con_vertice = PAPER_TABLE.get(backbone, PAPER_TABLE["camerahmr"])
    w = c.weights
    assert (c.lr, w.reg_orient, w.con_orient, w.con_pose, w.con_betas, w.con_vertice) == (
        lr, reg_orient, con, con, con, con_vertice
    )
    assert {k: getattr(w, k) for k in PAPER_SHARED} == PAPER_SHARED
    assert (c.lr_virtual, c.steps, c.warmup_steps, c.clip_grad_norm) == (1e-2, 200, 20, 0.1)
    assert (c.confidence_threshold, c.graph, c.init_strategy) == (0.9, "full", "weighted")
    # ours, all off: the full mesh in the vertex terms, no landmark calibration, no virtual_2d, ...
    assert c.vertex_subset == 0 and not c.landmark_calibration
    assert w.virtual_2d == 0 and c.view_outlier == 0 and c.virtual_con_triangulated == 1
    assert c.component == ("params" if backbone == "blazepose-fit" else "learned_token")
    # the embedded path keeps ours
    assert tta_defaults(backbone).vertex_subset == 256


def test_settings_stack_preset_then_table_then_flags() -> None:
    table = {"component": "decoder", "steps": 50, "weights": {"kp": 1.0}}
    c = resolve_tta("hmr2", table, preset="paper")
    assert (c.component, c.steps, c.weights.kp, c.lr, c.vertex_subset) == ("decoder", 50, 1.0, 1e-1, 0)
    c = resolve_tta("hmr2", table, preset="paper", component="query_token", steps=7)
    assert (c.component, c.steps) == ("query_token", 7)
    assert resolve_tta("blazepose-fit").component == "params"
    with pytest.raises(ConfigError, match="unknown optimisable component 'token'.*one of learned_token"):
        resolve_tta("hmr2", {"component": "token"})
    with pytest.raises(ConfigError, match="unknown --preset 'original'"):
        resolve_tta("hmr2", preset="original")


def test_options_check_the_preset_and_component_and_the_flip_test_follows_the_preset(tmp_path) -> None:
    rec = tmp_path / "x.mcap"
    assert ProcessOptions(input=rec).uses_flip_test()
    assert not ProcessOptions(input=rec, preset="paper").uses_flip_test()
    assert ProcessOptions(input=rec, preset="paper", flip_test=True).uses_flip_test()  # flags win
    with pytest.raises(ConfigError, match="--preset must be one of paper, not 'papers'"):
        ProcessOptions(input=rec, preset="papers")
    with pytest.raises(ConfigError, match="--component must be one of " + ", ".join(COMPONENTS)):
        ProcessOptions(input=rec, component="tokens")
    toml = tmp_path / "run.toml"
    toml.write_text('preset = "paper"\n[tta]\ncomponent = "decoderr"\n')
    with pytest.raises(ConfigError, match=r"run.toml: unknown optimisable component 'decoderr'"):
        load_options(rec, {}, toml)
    toml.write_text('preset = "paper"\ncomponent = "query_token"\n')
    options = load_options(rec, {}, toml)
    assert (options.preset, options.component) == ("paper", "query_token")
    assert options.config()["preset"] == "paper" and options.config()["component"] == "query_token"


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("presets")
    out = write_checkpoints(d)
    out["smpl"] = write_fake_smpl(d / "SMPL_NEUTRAL.npz")
    from mvhmr_logs.body import load_body_model

    out["scene"] = d / "scene.mcap"
    write_scene(out["scene"], load_body_model("smpl", smpl_model_path=out["smpl"]))
    return out


def _stages(files, **options):
    from mvhmr_logs.ingest.recording import IngestOptions, open_recording
    from mvhmr_logs.pipeline.stages import build_stages

    opts = ProcessOptions(input=files["scene"], detector="log", device="cpu", **options)
    cameras = dict(open_recording(files["scene"], IngestOptions()).cameras)
    return build_stages(opts, cameras, "cpu", "calibrated")


def test_the_component_reaches_the_backbone(files) -> None:
    smpl = dict(backbone="hmr2", checkpoint=files["hmr2"], body_model="smpl", smpl_model=files["smpl"])
    assert _stages(files, **smpl).backbone.component == "learned_token"
    table = _stages(files, **smpl, tta={"component": "query_token"})
    assert table.backbone.component == table.tta_config.component == "query_token"
    flag = _stages(files, **smpl, tta={"component": "query_token"}, component="decoder")
    assert flag.backbone.component == flag.tta_config.component == "decoder"
    paper = _stages(files, **smpl, preset="paper")
    assert paper.tta_config.vertex_subset == 0 and paper.tta_config.lr == 1e-1
    assert _stages(files).backbone.component == "params"  # blazepose-fit


def test_a_component_the_backbone_lacks_is_a_one_line_error(files) -> None:
    with pytest.raises(ConfigError, match="--backbone blazepose-fit cannot optimise component 'decoder'"):
        _stages(files, tta={"component": "decoder"})
    from mvhmr_logs.backbones.factory import make_backbone

    with pytest.raises(ConfigError, match="unknown optimisable component 'bogus'"):  # before the file is read
        make_backbone("hmr2", None, checkpoint=files["scene"].parent / "missing.ckpt", component="bogus")

    from typer.testing import CliRunner

    from mvhmr_logs.cli import app

    out = files["scene"].parent / "out"
    args = ["process", str(files["scene"]), "--detector", "log", "--component", "decoder", "-o", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code != 0 and isinstance(result.exception, ConfigError)  # main() prints it, exits
    message = str(result.exception)
    assert "cannot optimise component 'decoder'" in message and "\n" not in message
