"""Every pickle the project reads goes through one allow-list: a hostile file never runs its payload.

Each loader (SMPL .pkl and its J19 regressor, the HMR-family checkpoints and TokenHMR's tokenizer,
Anny's keypoint table) is handed files whose pickle calls a command that would create a marker file:
the payload raw, nested in a dict among valid arrays, and inside a ``torch.save`` zip. Each must be
refused with one line naming the global, and the marker must not exist afterwards.
"""

from __future__ import annotations

import io
import os
import pickle
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

from mvhmr_logs.errors import ModelFileError
from mvhmr_logs.eval.fake_smpl import fake_smpl_data, write_fake_smpl
from mvhmr_logs.safe_pickle import AllowListUnpickler, RefusedGlobal, load_pickle, plain_globals


class _System:
    """Unpickles into ``os.system(command)``."""

    def __init__(self, command: str) -> None:
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


class _Exec:
    """Unpickles into ``exec(code)``."""

    def __init__(self, code: str) -> None:
        self.code = code

    def __reduce__(self):
        return (exec, (self.code,))


class _Popen:
    """Unpickles into ``subprocess.Popen(argv)``."""

    def __init__(self, argv: list[str]) -> None:
        self.argv = argv

    def __reduce__(self):
        return (subprocess.Popen, (self.argv,))


def _payloads(marker: Path) -> list[tuple[object, str]]:
    """(object whose unpickling would create ``marker``, the global the refusal must name)."""
    return [
        (_System(f"touch {marker}"), os.system.__module__ + ".system"),  # posix.system
        (_Exec(f"open({str(marker)!r}, 'w').close()"), "builtins.exec"),
        (_Popen(["touch", str(marker)]), "subprocess.Popen"),
    ]


def _write(path: Path, obj: object, how: str, arrays: bool = True) -> Path:
    """``obj`` pickled ``how``; "nested": deep in a dict among a valid SMPL model's numpy arrays
    (``arrays``) or among the plain containers of a checkpoint."""
    if how == "raw":
        path.write_bytes(pickle.dumps(obj, protocol=2))
    elif how == "nested":
        data = dict(fake_smpl_data()) if arrays else {}
        data["state_dict"], data["hparams"], data["net"] = {}, {"deep": [1, {"x": obj}]}, {}
        path.write_bytes(pickle.dumps(data, protocol=2))
    elif how == "torch-zip":
        torch.save({"state_dict": {"w": torch.zeros(2)}, "net": {}, "hyper_parameters": {"cfg": obj}}, path)
    else:
        raise AssertionError(how)
    return path


HOW = ("raw", "nested", "torch-zip")


@pytest.mark.parametrize("how", HOW)
def test_smpl_model_file_refuses_code(tmp_path: Path, how: str) -> None:
    from mvhmr_logs.body.smpl import load_smpl_arrays

    marker = tmp_path / "ran"
    for i, (obj, name) in enumerate(_payloads(marker)):
        path = _write(tmp_path / f"evil{i}.pkl", obj, how)
        with pytest.raises(ModelFileError) as err:
            load_smpl_arrays(path)
        assert not marker.exists(), "the pickle's payload ran"
        message = str(err.value)
        assert "\n" not in message and str(path) in message
        if how != "torch-zip":
            assert f"pickles {name}" in message and "allow-list" in message, message


@pytest.mark.parametrize("how", HOW)
def test_smpl_through_the_body_registry_and_j19_refuse_code(tmp_path: Path, how: str) -> None:
    from mvhmr_logs.body import load_body_model
    from mvhmr_logs.body.smpl import SMPLBody

    marker = tmp_path / "ran"
    obj, name = _payloads(marker)[0]
    evil = _write(tmp_path / "SMPL_NEUTRAL.pkl", obj, how)
    with pytest.raises(ModelFileError):
        load_body_model("smpl", smpl_model_path=tmp_path)  # the folder form of --smpl-model
    assert not marker.exists()
    good = write_fake_smpl(tmp_path / "good" / "SMPL_NEUTRAL.pkl")
    j19 = tmp_path / "SMPL_to_J19.pkl"
    evil.rename(j19)
    with pytest.raises(ModelFileError) as err:
        SMPLBody(good, j19_regressor_path=j19)
    assert not marker.exists()
    assert "\n" not in str(err.value) and str(j19) in str(err.value)
    if how != "torch-zip":
        assert name in str(err.value)


def _checkpoint_loaders():
    from mvhmr_logs.backbones.camerahmr import load_camerahmr_net, load_flnet
    from mvhmr_logs.backbones.checkpoint import safe_load
    from mvhmr_logs.backbones.hmr2 import load_hmr2_net
    from mvhmr_logs.backbones.tokenhmr import load_tokenhmr_net

    return {
        "safe_load": lambda p: safe_load(p, "checkpoint"),
        "hmr2": load_hmr2_net,
        "camerahmr": load_camerahmr_net,
        "camerahmr-fov": load_flnet,
        "tokenhmr": lambda p: load_tokenhmr_net(p, p),
    }


@pytest.mark.parametrize("loader", ["safe_load", "hmr2", "camerahmr", "camerahmr-fov", "tokenhmr"])
@pytest.mark.parametrize("how", HOW)
def test_checkpoint_loaders_refuse_code(tmp_path: Path, loader: str, how: str) -> None:
    load = _checkpoint_loaders()[loader]
    marker = tmp_path / "ran"
    for i, (obj, name) in enumerate(_payloads(marker)):
        path = _write(tmp_path / f"evil{i}.ckpt", obj, how, arrays=False)
        with pytest.raises(ModelFileError) as err:
            load(path)
        assert not marker.exists(), "the checkpoint's payload ran"
        message = str(err.value)
        assert "\n" not in message and str(path) in message
        assert f"pickles {name}" in message and "allow-list" in message, message


@pytest.mark.parametrize("how", HOW)
def test_anny_keypoint_table_refuses_code(tmp_path: Path, how: str, monkeypatch: pytest.MonkeyPatch) -> None:
    import anny.paths

    from mvhmr_logs.body.anny_layouts import _coco_terms

    marker = tmp_path / "ran"
    (tmp_path / "data" / "keypoints").mkdir(parents=True)
    obj, name = _payloads(marker)[1]
    _write(tmp_path / "data" / "keypoints" / "coco.pth", obj, how, arrays=False)
    monkeypatch.setattr(anny.paths, "get_anny_root_dir", lambda: tmp_path)
    with pytest.raises(ModelFileError) as err:
        _coco_terms(torch.arange(10))
    assert not marker.exists()
    assert name in str(err.value) and "\n" not in str(err.value)


def test_allow_list_admits_arrays_and_refuses_by_name() -> None:
    data = {"a": np.arange(6.0).reshape(2, 3), "b": np.float32(2.5), "s": {1, 2}, "t": (1, "x", b"y")}
    for protocol in (0, 2, 4, 5):
        back = AllowListUnpickler(io.BytesIO(pickle.dumps(data, protocol=protocol)), plain_globals()).load()
        assert np.array_equal(back["a"], data["a"]) and back["b"] == data["b"] and back["t"] == data["t"]
    with pytest.raises(RefusedGlobal, match="posixpath.join is not on the allow-list"):
        AllowListUnpickler(io.BytesIO(pickle.dumps(os.path.join)), plain_globals()).load()


def test_wildcard_stand_in_never_resolves_the_real_name(tmp_path: Path) -> None:
    """``chumpy.*`` maps every chumpy name to the stand-in: ``chumpy.os.system`` is not os.system."""

    class StandIn:
        def __init__(self, *args) -> None:
            self.args = args

    marker = tmp_path / "ran"
    evil = (b"\x80\x02cchumpy.os\nsystem\nq\x00X" + len(f"touch {marker}").to_bytes(4, "little")
            + f"touch {marker}".encode() + b"\x85R.")
    path = tmp_path / "c.pkl"
    path.write_bytes(evil)
    out = load_pickle(path, "test file", {"chumpy.*": StandIn})
    assert isinstance(out, StandIn) and not marker.exists()
