"""`autorl task check` and the env flags of `autorl study create`, as a user runs them (real
subprocesses, real gymnasium envs; the example package through PYTHONPATH), and the probe's
term finding on envs whose reward has a constant or a key that doubles another."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from test_envs import POINTMASS

from autorl.cli.main import main
from autorl.client import Client
from autorl.rl.probe import probe
from helpers import ROOT, server_process


def autorl(*args: str, pythonpath: bool = False) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(POINTMASS), env.get("PYTHONPATH")]))
    return subprocess.run(
        [sys.executable, "-m", "autorl.cli.main", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=180,
        env=env,
    )


def test_task_check_proposes_the_components_of_a_user_env() -> None:
    args = ("task", "check", "PointMassReach-v0", "--gym-package", "autorl_pointmass")
    out = autorl(*args, "--steps", "300", "--json", pythonpath=True)
    assert out.returncode == 0, out.stderr
    found = json.loads(out.stdout)
    assert found["terms"] == ["reward_distance", "reward_ctrl", "reward_bonus"]
    assert found["exact"] and found["constant"] == 0.0 and found["residual"] <= 1e-9
    assert found["zero_terms"] == ["reward_bonus"]  # random actions never reach the target
    assert found["components"] == {
        "distance": "reward_distance",
        "ctrl": "reward_ctrl",
        "bonus": "reward_bonus",
    }
    assert 'packages = ["autorl_pointmass"]' in found["env_table"]
    assert "complete = true" in found["env_table"]
    stats = {s["name"] for s in found["statistics"]}
    assert {"return", "length", "distance: final", "distance: final_minus_initial"} <= stats
    table = autorl(*args, "--steps", "100", pythonpath=True)
    assert table.returncode == 0 and "[env.components]" in table.stdout
    assert "\\x0a" not in table.stdout  # (the CLI's console shows a newline in a string so)
    assert "--component distance=reward_distance" in table.stdout


def test_task_check_refuses_what_cannot_run_in_one_line(
    capsys: pytest.CaptureFixture[str],
) -> None:
    # A process of its own for one (the exit status and stderr as a shell sees them), in this
    # one for the others.
    out = autorl("task", "check", "My-v0", "--gym-package", "autorl_no_such_package")
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr == (
        "autorl: package 'autorl_no_such_package' (for My-v0) does not import: "
        "ModuleNotFoundError: No module named 'autorl_no_such_package'\n"
    )
    for args, message in (
        (("Nope-v0",), "cannot make env 'Nope-v0'"),
        (("CartPole-v1",), "action space is Discrete(2)"),
        (("Pusher-v5", "--env-kwarg", "colour=3"), "unexpected keyword argument 'colour'"),
    ):
        assert main(["task", "check", *args]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err


def test_the_probe_finds_a_constant_and_prefers_reward_named_keys() -> None:
    standup = probe("HumanoidStandup-v5", steps=40)
    assert standup.terms == ["reward_linup", "reward_quadctrl", "reward_impact"]
    assert standup.constant == 1.0 and standup.exact  # gymnasium's +1, in no info key
    assert standup.components()["constant"] == 1.0
    hopper = probe("Hopper-v5", steps=60)
    # x_velocity equals reward_forward (weight 1) and reward_survive is 1 while healthy: the
    # reward-named keys win over both "x_velocity + ..." and "... + a constant 1".
    assert hopper.terms == ["reward_forward", "reward_ctrl", "reward_survive"]
    assert hopper.constant == 0.0 and ["x_velocity", "reward_ctrl", "reward_survive"] not in [
        hopper.terms
    ]
    assert hopper.objective_flag() == "distance"  # x_position at reset


def test_study_create_declares_an_env_checked_here_first(
    sqlite_url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    pusher = ["study", "create", "--task", "Pusher-v5", "--component", "dist=reward_dist"]
    pusher += ["--component", "ctrl=reward_ctrl"]
    # Never reaches the server: the local check refuses first.
    assert main([*pusher, "--complete", "--server", "http://127.0.0.1:9"]) == 2
    assert "info key 'reward_near'" in capsys.readouterr().err
    assert main(["study", "create", "--task", "X-v0", "--component", "residual=r"]) == 2
    assert "reserved for the residual" in capsys.readouterr().err
    assert main(["study", "create", "--task", "X-v0", "--complete"]) == 2
    assert "give its reward terms with --component" in capsys.readouterr().err
    with server_process(sqlite_url) as url:
        made = [*pusher, "--component", "near=reward_near", "--component-box", "ctrl=0.01,100,log"]
        made += ["--complete", "--task-objective", "info:reward_dist:final", "--trials", "3"]
        assert main([*made, "--server", url, "--json"]) == 0
        study = json.loads(capsys.readouterr().out)
        assert study["config"]["env"] == {
            "components": {
                "dist": {"key": "reward_dist"},
                "ctrl": {"key": "reward_ctrl", "min": 0.01, "max": 100.0, "scale": "log"},
                "near": {"key": "reward_near"},
            },
            "complete": True,
            "objective": {"info": "reward_dist"},  # reduce "final" is the default
        }
        assert [p["name"] for p in study["parameters"]] == ["dist", "ctrl", "near"]
        assert study["requires"] == [] and study["counts"] == {"queued": 1}
        # A package this machine does not have: not checked here (the workers will), and the
        # study requires it.
        far = ["study", "create", "--task", "Far-v0", "--gym-package", "autorl_somewhere_else"]
        assert main([*far, "--component", "a=reward_a", "--server", url, "--json"]) == 0
        out = capsys.readouterr()
        assert "not checked here" in out.err
        far_study = json.loads(out.out)
        assert far_study["requires"] == ["package:autorl_somewhere_else"]
        # A worker without it asks for work (and gets Pusher's trial): status says what the
        # other study waits for.
        with Client(url) as c:
            assert c.work("plain", ["autorl-worker"], capabilities=[]) is not None
        assert main(["status", "--server", url]) == 0
        words = " ".join(capsys.readouterr().out.split())  # (the terminal's width wraps lines)
        assert (
            f"study {far_study['id']} (far-v0-ppo-reward-task-s0): waiting for a worker with "
            "package:autorl_somewhere_else"
        ) in words
