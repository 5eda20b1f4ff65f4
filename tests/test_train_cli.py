"""The training CLIs: bad input exits 2 with one line and writes nothing; a tiny lifter run attaches."""
import contextlib
import json

import pytest

from seqprior.checkpoint import CheckpointError
from seqprior.prior import DEFAULT_CHECKPOINT, Prior
from train import cli as train_cli
from train import lifter_cli

TINY_LIFTER = {"lifter": {"width": 16, "dilations": [1]},
               "train": {"steps": 2, "warmup": 1, "val_every": 100, "ckpt_every": 1, "val_windows": 2,
                         "stats_batches": 1},
               "data": {"frames": 16, "batch_size": 2}}


@pytest.mark.parametrize("argv", [["--bvh", "no/such/dir"], ["--init", "no/such.pt"], ["--config", "no/such.json"],
                                  ["--steps", "0"], ["--export", "."]])
def test_train_bad_input(argv, tmp_path, capsys):
    preset = [] if argv[0] == "--config" else ["--preset", "tiny"]    # --config and --preset exclude each other
    assert train_cli.main(["--out", str(tmp_path / "run"), *argv, *preset]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("seqprior-train:")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("cli", [train_cli, lifter_cli])
def test_train_clis_refuse_a_file_as_out_and_a_folder_of_unreadable_bvh(cli, tmp_path, capsys):
    args = ["--preset", "tiny"] if cli is train_cli else []
    (tmp_path / "taken").write_text("not a folder")
    (tmp_path / "bvh").mkdir()
    (tmp_path / "bvh" / "broken.bvh").write_text("HIERARCHY\n")
    cases = [(["--out", str(tmp_path / "taken")], "is a file"),
             (["--out", str(tmp_path / "run"), "--bvh", str(tmp_path / "bvh"), "--steps", "1"],
              "no .bvh file could be read")]
    for argv, words in cases:
        with pytest.warns(UserWarning) if "--bvh" in argv else contextlib.nullcontext():
            assert cli.main([*args, *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], err
    assert (tmp_path / "taken").read_text() == "not a folder" and not (tmp_path / "run").exists()


def test_lifter_cli_bad_input_and_tiny_run_attaches(tmp_path, capsys, tiny_checkpoint):
    cfg = tmp_path / "lifter.json"
    cfg.write_text(json.dumps(TINY_LIFTER))
    bad = [["--config", str(tmp_path / "missing.json")], ["--config", str(cfg), "--attach", str(tmp_path / "none.pt")],
           ["--config", str(cfg), "--bvh", str(tmp_path / "nodir")], ["--config", str(cfg), "--steps", "0"]]
    for argv in bad:
        assert lifter_cli.main([*argv, "--out", str(tmp_path / "run")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("seqprior-train-lifter:")
        assert not (tmp_path / "run").exists()
    prior_copy = tmp_path / "prior.pt"
    prior_copy.write_bytes(tiny_checkpoint.read_bytes())
    assert lifter_cli.main(["--config", str(cfg), "--out", str(tmp_path / "run"), "--attach", str(prior_copy)]) == 0
    assert Prior.load(prior_copy).lifter is not None
    # a lifter run's checkpoint is not a prior: refused as --attach and as seqprior-infer's --checkpoint
    run_ck = str(tmp_path / "run" / "last.pt")
    capsys.readouterr()
    assert lifter_cli.main(["--config", str(cfg), "--out", str(tmp_path / "run2"), "--attach", run_ck]) == 2
    assert "not a prior checkpoint" in capsys.readouterr().err and not (tmp_path / "run2").exists()
    from infer.cli import main as infer_main
    from seqprior.skeleton import ASSETS
    example = str(ASSETS / "examples" / "walk_clean")
    assert infer_main([example, "-o", str(tmp_path / "o.npz"), "--checkpoint", run_ck]) == 2
    assert "not a prior checkpoint" in capsys.readouterr().err and not (tmp_path / "o.npz").exists()
    with pytest.raises(CheckpointError, match="not a prior checkpoint but a lifter run's"):
        Prior.load(run_ck)
    assert train_cli.main(["--preset", "tiny", "--out", str(tmp_path / "run3"), "--init", run_ck]) == 2
    assert "not a prior checkpoint" in capsys.readouterr().err and not (tmp_path / "run3").exists()


def test_shipped_training_configs_load():
    from pathlib import Path
    from seqprior.config import load_config
    from seqprior.lifter_training import load_lifter_run
    configs = sorted((Path(__file__).resolve().parent.parent / "train" / "configs").glob("*.json"))
    assert len(configs) >= 4
    for path in configs:
        run = load_lifter_run(path) if path.stem.startswith("lifter") else load_config(path)
        assert run.data.holdout == ("01_14", "05_20", "08_11", "09_12"), path.name
    assert load_lifter_run(configs[0].parent / "lifter_reversed.json").data.reverse_prob == 0.5
    assert load_lifter_run(configs[0].parent / "lifter_hidden_w3.json").train.hidden_weight == 3.0


@pytest.mark.skipif(not DEFAULT_CHECKPOINT.exists(), reason="no shipped checkpoint")
def test_shipped_prior_was_trained_with_the_config_the_readme_names():
    """The shipped prior's last stage (README, Shipped checkpoint) is `prior_short_clips.json`: the
    checkpoint records the model, diffusion, training and data configs it was trained with (fields
    added to the configs since then read as their defaults, which keep the behaviour it was trained with)."""
    import dataclasses
    from seqprior.checkpoint import load_checkpoint
    from seqprior.config import from_dict, load_config
    recorded = load_checkpoint(DEFAULT_CHECKPOINT)["config"]
    run = load_config(DEFAULT_CHECKPOINT.parent.parent / "train" / "configs" / "prior_short_clips.json")
    as_json = lambda x: json.loads(json.dumps(x))  # noqa: E731  (tuples and lists alike)
    for section in ("model", "diffusion", "train", "data"):
        given = dataclasses.asdict(getattr(run, section))
        read = dataclasses.asdict(from_dict(type(getattr(run, section)), recorded[section]))
        if section == "data":                                         # filled from --bvh, not the file
            del given["bvh_dir"], read["bvh_dir"]
        assert as_json(given) == as_json(read), section
    assert recorded["data"]["short_clip_speed"] == 0.5


BAD_CONFIGS = [(train_cli, {"preset": "tiny", "train": {"steps": "ten"}}, "TrainConfig.steps: expected int"),
               (train_cli, {"preset": "tiny", "model": {"width": 32.5}}, "ModelConfig.width: expected int"),
               (train_cli, [1, 2], "a config is a JSON object"),
               (lifter_cli, {"train": {"steps": 2.5}}, "LifterTrainConfig.steps: expected int"),
               (lifter_cli, [1, 2], "expected a JSON object")]


@pytest.mark.parametrize("cli,doc,words", BAD_CONFIGS)
def test_config_values_of_the_wrong_kind_exit_2_naming_the_field(cli, doc, words, tmp_path, capsys):
    cfg = tmp_path / "bad.json"
    cfg.write_text(json.dumps(doc))
    assert cli.main(["--config", str(cfg), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("cli", [train_cli, lifter_cli])
def test_train_clis_refuse_a_run_folder_they_cannot_write(cli, tmp_path, capsys, monkeypatch):
    import seqprior.files

    def refuse(**kw):
        raise PermissionError(13, "Permission denied")
    monkeypatch.setattr(seqprior.files.tempfile, "TemporaryFile", refuse)
    args = ["--preset", "tiny"] if cli is train_cli else []
    assert cli.main([*args, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot write the run folder" in err[0] and not (tmp_path / "run").exists()
