"""The layertm command line: the JSON of lobes, albedo and brdf, tables, and clean user errors."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

import tm_core
from service.cli import main
from service.commands._common import format_table
from service.operations.brdf import directions
from service.operations.encoding import jsonable
from service.progress import ProgressBar
from service.schema import StackSpec, parse_stack

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
DUSTY = str(EXAMPLES / "dusty_gold.json")


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def run_json(capsys, *argv: str):
    code, out, err = run(capsys, *argv, "--json")
    assert code == 0, err
    return json.loads(out)


def fail(capsys, *argv: str) -> str:
    """Run a command that must fail: exit code 2, a message on stderr, nothing on stdout."""
    try:
        code = main(list(argv))
    except SystemExit as e:  # argparse rejects malformed arguments itself
        code = e.code
    out, err = capsys.readouterr()
    assert code == 2
    assert out == ""
    assert "Traceback" not in err
    return err


@pytest.fixture
def dusty() -> tm_core.Stack:
    return parse_stack(Path(DUSTY).read_bytes())


# --------------------------------------------------------------------------- schema


def test_schema_prints_the_generated_json_schema(capsys):
    code, out, _ = run(capsys, "schema")
    assert code == 0
    assert json.loads(out) == StackSpec.model_json_schema()


# --------------------------------------------------------------------------- lobes


def test_lobes_json_shape_and_values(capsys, dusty):
    data = run_json(capsys, "lobes", DUSTY, "--theta", "30")
    assert set(data) == {"theta_deg", "lobes", "albedo"}
    assert data["theta_deg"] == 30 and isinstance(data["theta_deg"], int)
    ref = tm_core.lobes(dusty, np.array([math.cos(math.radians(30))]))
    # Only the lobes with energy are listed (dusty gold has zero-weight lobes at 30 deg).
    listed = [j for j in range(ref.n_lobes) if np.any(ref.energy[0, j] != 0)]
    assert 0 < len(listed) < ref.n_lobes
    assert len(data["lobes"]) == len(listed)
    for j, lobe in zip(listed, data["lobes"], strict=True):
        assert set(lobe) == {"weight", "alpha", "retro", "flux", "component"}
        assert lobe["flux"] in ("primary", "forward", "backward")
        assert isinstance(lobe["retro"], bool) and isinstance(lobe["component"], int)
        assert lobe["component"] == int(ref.component[j]) and lobe["flux"] == str(ref.flux[j])
        np.testing.assert_allclose(lobe["weight"], ref.energy[0, j], rtol=1e-12)
        assert lobe["alpha"] == pytest.approx(float(ref.alpha[0, j]), rel=1e-12)
        assert any(w != 0 for w in lobe["weight"])
    np.testing.assert_allclose(
        data["albedo"], tm_core.albedo(dusty, math.cos(math.radians(30))), rtol=1e-12
    )


def test_lobes_several_angles_give_one_object_per_angle(capsys):
    data = run_json(capsys, "lobes", DUSTY, "--theta", "0", "60")
    assert [d["theta_deg"] for d in data] == [0, 60]


def test_lobes_table(capsys):
    code, out, err = run(capsys, "lobes", DUSTY, "--theta", "30")
    assert code == 0 and err == ""
    assert out.startswith("dusty_gold: tmx lobes at theta_i = 30 deg")  # the default model
    assert "weight R" in out and "primary" in out and "albedo" in out


# --------------------------------------------------------------------------- albedo


@pytest.mark.parametrize("model", ["tmx", "tm6", "belcour"])
def test_albedo_json(capsys, dusty, model):
    data = run_json(capsys, "albedo", DUSTY, "--theta", "0", "30", "60", "75", "--model", model)
    assert set(data) == {"model", "theta_deg", "albedo"}
    assert data["model"] == model and data["theta_deg"] == [0, 30, 60, 75]
    mu = np.cos(np.radians([0, 30, 60, 75]))
    np.testing.assert_allclose(data["albedo"], tm_core.albedo(dusty, mu, model=model), rtol=1e-12)


def test_albedo_mc_json_has_standard_errors_and_is_reproducible(capsys, dusty):
    from tm_core import mc

    argv = ("albedo", DUSTY, "--theta", "0", "60", "--model", "mc", "--samples", "2000",
            "--seed", "7")
    data = run_json(capsys, *argv)
    assert set(data) == {"model", "theta_deg", "albedo", "stderr", "samples", "seed"}
    assert (data["model"], data["samples"], data["seed"]) == ("mc", 2000, 7)
    albedo, stderr = np.array(data["albedo"]), np.array(data["stderr"])
    assert albedo.shape == stderr.shape == (2, 3)
    assert np.all(stderr > 0) and np.all(stderr < 0.05)
    est = mc.albedo(dusty, np.cos(np.radians([0, 60])), n_samples=2000, seed=7)
    np.testing.assert_allclose(albedo, est.value, rtol=1e-12)  # JSON may round to 13 digits
    assert run_json(capsys, *argv) == data  # same seed, same numbers


def test_albedo_table(capsys):
    code, out, _ = run(capsys, "albedo", DUSTY, "--theta", "0", "45")
    assert code == 0
    lines = out.splitlines()
    assert lines[0] == "dusty_gold: directional albedo (tmx)"  # the default model
    assert lines[1].split() == ["theta_deg", "albedo", "R", "albedo", "G", "albedo", "B"]
    assert lines[3].split()[0] == "0" and lines[4].split()[0] == "45"


# --------------------------------------------------------------------------- brdf


def test_direction_convention():
    wi, wo = directions(30, [(40, 180), (60, 0), (0, 90)])
    np.testing.assert_allclose(wi, [0.5, 0, math.sqrt(3) / 2])
    s40, c40 = math.sin(math.radians(40)), math.cos(math.radians(40))
    np.testing.assert_allclose(wo[0], [-s40, 0, c40], atol=1e-15)  # phi 180: mirror side
    np.testing.assert_allclose(wo[1], [math.sin(math.radians(60)), 0, 0.5], atol=1e-15)
    np.testing.assert_allclose(wo[2], [0, 0, 1], atol=1e-15)


@pytest.mark.parametrize("model", ["tmx", "tm6", "belcour"])
def test_brdf_json(capsys, dusty, model):
    data = run_json(
        capsys, "brdf", DUSTY, "--theta-i", "30", "--wo", "40,180", "60,0", "--model", model
    )
    assert set(data) == {"model", "theta_i_deg", "wo_deg", "f"}
    assert data["model"] == model and data["theta_i_deg"] == 30
    assert data["wo_deg"] == [[40, 180], [60, 0]]
    wi, wo = directions(30, [(40, 180), (60, 0)])
    ref = tm_core.brdf(dusty, np.broadcast_to(wi, wo.shape), wo, model=model)
    np.testing.assert_allclose(data["f"], ref, rtol=1e-12)
    assert np.array(data["f"]).shape == (2, 3)


def test_brdf_mc_json(capsys, dusty):
    from tm_core import mc

    data = run_json(
        capsys, "brdf", DUSTY, "--theta-i", "30", "--wo", "40,180", "60,0", "--model", "mc",
        "--samples", "1000", "--seed", "5",
    )
    assert set(data) == {"model", "theta_i_deg", "wo_deg", "f", "stderr", "samples", "seed"}
    assert np.array(data["f"]).shape == np.array(data["stderr"]).shape == (2, 3)
    wi, wo = directions(30, [(40, 180), (60, 0)])
    est = mc.brdf(dusty, np.broadcast_to(wi, wo.shape), wo, n_samples=1000, seed=5)
    np.testing.assert_allclose(data["f"], est.value, rtol=1e-12)  # JSON may round to 13 digits
    np.testing.assert_allclose(data["stderr"], est.stderr, rtol=1e-12)


def test_brdf_table(capsys):
    code, out, _ = run(capsys, "brdf", DUSTY, "--theta-i", "30", "--wo", "40,180", "60,0")
    assert code == 0
    lines = out.splitlines()
    assert lines[0].startswith("dusty_gold: BRDF f(wi, wo) [1/sr] at theta_i = 30 deg (tmx)")
    assert lines[3].split()[:2] == ["40", "180"] and lines[4].split()[:2] == ["60", "0"]


# --------------------------------------------------------------------------- errors


def test_missing_file(capsys):
    assert fail(capsys, "albedo", "no/such.json") == "layertm: error: no/such.json: no such file\n"


def test_directory_instead_of_file(capsys, tmp_path):
    err = fail(capsys, "lobes", str(tmp_path))
    assert err == f"layertm: error: {tmp_path}: is a directory, not a stack file\n"


def test_bad_json_reports_line_and_column(capsys, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{\n  "layers": [\n    {"type": "dielectric" "ior": 1.5}\n  ]\n}\n')
    err = fail(capsys, "lobes", str(bad))
    assert err == (
        f"layertm: error: {bad}: invalid JSON at line 3, column 27: Expecting ',' delimiter\n"
    )


def test_schema_problems_are_listed_with_field_paths(capsys, tmp_path):
    doc = json.loads(Path(DUSTY).read_text())
    doc["layers"][1]["g"] = 1.2
    doc["layers"][0]["alpha"] = -1
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    err = fail(capsys, "brdf", str(bad), "--theta-i", "30", "--wo", "40,180")
    assert err.splitlines() == [
        f"layertm: error: {bad}: layers[0].alpha: must be in [0, 1]",
        f"layertm: error: {bad}: layers[1].g: must be in (-1, 1)",
    ]


@pytest.mark.parametrize(("argv", "model"), [([], "tmx"), (["--model", "tm6"], "tm6")])
def test_diffuse_base_is_rejected_for_analytic_models_with_a_field_error(
    capsys, tmp_path, argv, model
):
    path = tmp_path / "lambert.json"
    layers = [{"type": "dielectric", "ior": 1.5}, {"type": "diffuse", "albedo": 0.5}]
    path.write_text(json.dumps({"layers": layers}))
    err = fail(capsys, "albedo", str(path), *argv)
    assert err == (
        f"layertm: error: {path}: layers[1]: a diffuse base is not supported by {model} "
        "(only the mc model accepts it)\n"
    )


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["albedo", DUSTY, "--theta", "95"], "polar angle must be in [0, 89.9] degrees, got 95"),
        (["albedo", DUSTY, "--theta", "abc"], "angle: expected a number, got 'abc'"),
        (["albedo", DUSTY, "--theta", "nan"], "angle: must be finite, got 'nan'"),
        (
            ["brdf", DUSTY, "--theta-i", "30", "--wo", "40"],
            "expected THETA,PHI in degrees, got '40'",
        ),
        (["brdf", DUSTY, "--theta-i", "-5", "--wo", "40,0"], "polar angle must be in [0, 89.9]"),
        (
            ["albedo", DUSTY, "--model", "mc", "--samples", "0"],
            "expected a positive integer, got 0",
        ),
        (["albedo", DUSTY, "--model", "tm9"], "invalid choice: 'tm9'"),
    ],
)
def test_bad_arguments_exit_2_with_a_message(capsys, argv, needle):
    err = fail(capsys, *argv)
    assert needle in err


# --------------------------------------------------------------------------- helpers


def test_progress_bar_is_silent_for_quick_runs_and_reports_long_ones():
    times = iter([0.0, 0.2, 0.4])
    out = io.StringIO()
    with ProgressBar("quick", stream=out, clock=times.__next__) as bar:
        bar(0.5)
        bar(1.0)
    assert out.getvalue() == ""
    times = iter([0.0, *np.linspace(0.5, 5.0, 20)])
    out = io.StringIO()
    with ProgressBar("slow", stream=out, clock=times.__next__) as bar:
        for i in range(1, 21):
            bar(i, 20)
    lines = out.getvalue().splitlines()
    assert 5 <= len(lines) <= 11  # at most one line per 10 % when not on a terminal
    assert lines[-1].startswith("slow: 100% (5.0 s)")


def test_progress_bar_redraws_one_line_on_a_terminal():
    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    out = Tty()
    times = iter([0.0, 2.0, 3.0])
    with ProgressBar("mc", stream=out, clock=times.__next__, width=10) as bar:
        bar(1, 2)
        bar(2, 2)
    assert out.getvalue() == "\rmc [#####.....]  50%    2.0 s\rmc [##########] 100%    3.0 s\n"


def test_jsonable_and_table_helpers():
    assert jsonable({"a": np.array([1.0, np.nan]), "b": np.int64(3), "c": np.bool_(True)}) == {
        "a": [1.0, None], "b": 3, "c": True}
    assert jsonable(np.array([np.inf, -np.inf, np.nan])) == [None, None, None]
    # 13 significant digits: the arithmetic's last-digit noise goes, the value stays.
    assert jsonable([0.09999999999999987, 1 / 3, 1e-300, -2.5e7]) == [
        0.1, 0.3333333333333, 1e-300, -2.5e7]
    assert json.dumps(jsonable({"x": np.float64(0.1) * 3})) == '{"x": 0.3}'
    table = format_table(["x", "name"], [[1.5, "a"], [10.25, "bb"]])
    assert table.splitlines() == ["      x  name", "-------  ----", " 1.5000  a", "10.2500  bb"]


# --------------------------------------------------------------------------- output paths


def test_check_output_path_accepts_a_writable_file_and_leaves_nothing(tmp_path):
    from service.commands._common import check_output_path

    assert check_output_path(tmp_path / "x.png") == tmp_path / "x.png"
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("target", "message"), [
    ("{tmp}/no/dir/x.png", "folder {tmp}/no/dir does not exist"),
    ("{tmp}/file/x.png", "{tmp}/file is not a folder"),
    ("{tmp}", "is a directory, not a file"),
    ("/proc/x.png", "cannot write in /proc"),
])
def test_check_output_path_names_the_problem_in_one_line(target, message, tmp_path):
    from service.commands._common import CLIError, check_output_path

    if target.startswith("/proc") and not Path("/proc/self").exists():
        pytest.skip("no /proc on this platform")
    (tmp_path / "file").write_text("")
    with pytest.raises(CLIError) as info:
        check_output_path(target.format(tmp=tmp_path))
    text = str(info.value)
    assert "\n" not in text and message.format(tmp=tmp_path) in text
    assert text.startswith(f"-o/--output {target.format(tmp=tmp_path)}: ")
    assert [p.name for p in tmp_path.iterdir()] == ["file"]


def test_check_output_dir_allows_a_new_folder_but_not_a_file(tmp_path):
    from service.commands._common import CLIError, check_output_dir

    assert check_output_dir(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "file").write_text("")
    with pytest.raises(CLIError, match="exists and is not a directory"):
        check_output_dir(tmp_path / "file")
    with pytest.raises(CLIError, match="is not a folder"):
        check_output_dir(tmp_path / "file" / "sub")


# --------------------------------------------------------------------------- hostile inputs

_BAD_FILES = {
    "trailing.json": '{"layers": [{"type": "conductor", "material": "gold", "alpha": 0.1},]}',
    "truncated.json": '{"layers": [{"type": "conductor", "ior": ',
    "empty.json": "",
    "types.json": '{"layers": "gold"}',
    "range.json": '{"layers": [{"type": "conductor", "material": "gold", "alpha": 5}]}',
    "preset.json": '{"layers": [{"type": "conductor", "material": "unobtainium", "alpha": 0.1}]}',
    "inf.json": '{"layers": [{"type": "conductor", "ior": 1e400, "k": 3, "alpha": 0.1}]}',
    "ok.json": '{"layers": [{"type": "conductor", "material": "gold", "alpha": 0.1}]}',
}
_WRITES = {  # sub-command -> (its output option and a file name, cheap options)
    "preview": (["-o", "{out}.png"], ["--size", "8"]),
    "plot": (["-o", "{out}.png"], []),
    "convert": (["-o", "{out}.usda"], []),
    "validate": (["--out", "{out}"], ["--samples", "10"]),
}
_READERS = {
    "lobes": [], "albedo": [], "brdf": ["--theta-i", "30", "--wo", "40,180"],
    **{cmd: [*out, *extra] for cmd, (out, extra) in _WRITES.items()},
}
_FILE_CASES = [
    ("missing.json", "no such file"), ("dir", "is a directory"),
    ("trailing.json", "invalid JSON at line 1, column"), ("truncated.json", "invalid JSON"),
    ("empty.json", "invalid JSON"), ("types.json", "layers:"),
    ("range.json", "layers[0].alpha"), ("preset.json", "unobtainium"),
    ("inf.json", "layers[0].ior"),
]
_OPTION_CASES = [
    (["lobes", "{ok}", "--theta", "95"], "--theta"),
    (["lobes", "{ok}", "--theta", "abc"], "--theta"),
    (["lobes", "{ok}", "--theta", "nan"], "--theta"),
    (["lobes", "{ok}", "--model", "nope"], "--model"),
    (["albedo", "{ok}", "--model", "mc", "--samples", "0"], "--samples"),
    (["albedo", "{ok}", "--model", "mc", "--seed", "x"], "--seed"),
    (["brdf", "{ok}", "--theta-i", "30", "--wo", "40"], "--wo"),
    (["brdf", "{ok}", "--theta-i", "30", "--wo", "90,0"], "--wo"),
    (["brdf", "{ok}", "--theta-i", "30", "--wo", "40,inf"], "--wo"),
    (["brdf", "{ok}", "--wo", "40,0"], "--theta-i"),
    (["preview", "{ok}", "-o", "{tmp}/x.png", "--size", "0"], "--size"),
    (["preview", "{ok}", "-o", "{tmp}/x.png", "--size", "100000"], "--size"),
    (["preview", "{ok}", "-o", "{tmp}/x.jpg"], "-o/--output"),
    (["preview", "{ok}", "-o", "{tmp}/x.png", "--light", "95,0"], "--light"),
    (["preview", "{ok}", "-o", "{tmp}/x.png", "--env", "moon"], "--env"),
    (["plot", "{ok}", "-o", "{tmp}/x.png", "--compare", "nope"], "--compare"),
    (["convert", "{ok}", "-o", "{tmp}/x.obj"], "unknown format"),
    (["convert", "{ok}", "-o", "{tmp}/x.usda", "--balance", "nan"], "--balance"),
    (["convert", "{ok}", "-o", "{tmp}/x.usda", "--model", "mc"], "--model"),
    (["validate", "{ok}", "--out", "{tmp}/v", "--models", "nope"], "--models"),
    (["validate", "{ok}", "--out", "{tmp}/ok.json"], "exists and is not a directory"),
    (["schema", "--indent", "100000000"], "--indent"),
    (["serve", "--port", "abc"], "--port"),
    (["serve", "--port", "70000"], "--port"),
    (["serve", "--workers", "0"], "--workers"),
    (["serve", "--graceful-timeout", "-5"], "--graceful-timeout"),
    (["serve", "--read-timeout", "nan"], "--read-timeout"),
    (["serve", "--max-connections", "0"], "--max-connections"),
    (["nosuchcommand"], "invalid choice"),
    ([], "COMMAND"),
    (["lobes"], "STACK.json"),
]


def _hostile_dir(tmp_path: Path) -> dict[str, str]:
    for name, text in _BAD_FILES.items():
        (tmp_path / name).write_text(text)
    (tmp_path / "dir").mkdir()
    (tmp_path / "afile").write_text("")
    return {"tmp": str(tmp_path), "ok": str(tmp_path / "ok.json")}


def _one_line_error(capsys, argv: list[str], names: str) -> None:
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 2, (argv, err)
    assert "Traceback" not in err and out == ""
    lines = err.splitlines()
    assert len(lines) == 1 and names in lines[0], (argv, err)


@pytest.mark.parametrize("command", sorted(_READERS))
@pytest.mark.parametrize(("stack", "names"), _FILE_CASES)
def test_every_command_refuses_a_bad_stack_file_in_one_line(command, stack, names, tmp_path,
                                                            capsys):
    where = _hostile_dir(tmp_path)
    options = [a.format(out=f"{where['tmp']}/out") for a in _READERS[command]]
    _one_line_error(capsys, [command, f"{where['tmp']}/{stack}", *options], names)
    assert not (tmp_path / "out").exists() and not list(tmp_path.glob("out.*"))


@pytest.mark.parametrize(("argv", "names"), _OPTION_CASES)
def test_every_bad_option_is_one_line_naming_it(argv, names, tmp_path, capsys):
    where = _hostile_dir(tmp_path)
    _one_line_error(capsys, [a.format(**where) for a in argv], names)


@pytest.mark.parametrize("command", sorted(_WRITES))
@pytest.mark.parametrize(("target", "names"), [
    ("{tmp}/no/dir/out", "folder {tmp}/no/dir does not exist"),
    ("{tmp}/afile/out", "{tmp}/afile is not a folder"),
    ("/proc/layertm-out", "cannot write in /proc"),
])
def test_every_writing_command_checks_its_output_before_working(command, target, names,
                                                                 tmp_path, capsys, monkeypatch):
    if target.startswith("/proc") and not Path("/proc/self").exists():
        pytest.skip("no /proc on this platform")
    where = _hostile_dir(tmp_path)

    def no_work(*args, **kwargs):
        raise AssertionError("the output must be checked before any work")

    monkeypatch.setattr("service.commands._common.load_spec", no_work)
    monkeypatch.setattr("service.commands.validate.load_spec", no_work)
    out, extra = _WRITES[command]
    target = target.format(**where)
    argv = [command, where["ok"], *[a.format(out=target) for a in out], *extra]
    if command == "validate" and "no/dir" in target:
        pytest.skip("validate --out creates a missing folder and its parents")
    _one_line_error(capsys, argv, names.format(**where))


def test_a_full_disk_is_one_line_not_a_traceback(tmp_path, capsys, monkeypatch):
    import errno

    import usd_export

    def full(path, data):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(usd_export, "write_atomic", full)
    _one_line_error(capsys, ["convert", DUSTY, "-o", str(tmp_path / "x.usda"), "--model", "tm6"],
                    "No space left on device")


def _layertm(*argv: str, **kwargs):
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    return subprocess.Popen([sys.executable, "-m", "service.cli", *argv], cwd=root,
                            stderr=subprocess.PIPE, text=True, **kwargs)


@pytest.mark.slow
def test_ctrl_c_during_a_long_run_is_one_line_and_exit_130():
    import signal
    import subprocess
    import time

    proc = _layertm("albedo", DUSTY, "--model", "mc", "--samples", "100000000",
                    stdout=subprocess.DEVNULL)
    time.sleep(3.0)  # imports done, Monte Carlo running
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert "Traceback" not in err and err.rstrip().endswith("layertm: interrupted")


@pytest.mark.slow
def test_a_reader_that_closes_stdout_ends_the_command_quietly():
    import subprocess

    thetas = [str(t) for t in range(90)]
    proc = _layertm("lobes", DUSTY, "--model", "tm6", "--theta", *thetas, stdout=subprocess.PIPE)
    assert proc.stdout is not None
    proc.stdout.close()  # as `| head -c1` does once it has its byte
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0 and err == ""


def test_an_unreadable_stack_file_is_one_line(tmp_path, capsys, monkeypatch):
    stack = tmp_path / "locked.json"
    stack.write_text(_BAD_FILES["ok.json"])

    def denied(self):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "read_bytes", denied)  # chmod 000 does not stop root
    _one_line_error(capsys, ["lobes", str(stack)], f"{stack}: cannot read: Permission denied")
