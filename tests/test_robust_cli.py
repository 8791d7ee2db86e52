"""Out-of-range and non-numeric values for every option of every subcommand (issue 9).

The parser is walked (subcommands and bench names alike), so a command added later is
covered without editing this file. Three layers:

* every option's ``type`` function, called directly on generated junk, either returns or
  raises one of the errors argparse turns into a message (never anything else);
* every bounded numeric option (``_common.number``) refuses values out of its range, NaN
  and infinities; numeric options without bounds are listed;
* through ``furfit._cli.main`` in-process: a bad value is exit 2 with one line on stderr
  naming the option, and nothing is written.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import os
from pathlib import Path

import pytest
from _robust_fuzz import fuzz
from hypothesis import assume
from hypothesis import strategies as st

from furfit._cli import build_parser, main



def _walk(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()):
    """(argv prefix, parser) for every leaf command, e.g. (("bench", "generate"), …)."""
    children = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not children and prefix:
        yield prefix, parser
    for action in children:
        for name, sub in action.choices.items():
            yield from _walk(sub, prefix + (name,))


COMMANDS = list(_walk(build_parser()))
#: (argv prefix, action) of every option or positional whose type parses text.
TYPED = [(prefix, action) for prefix, parser in COMMANDS for action in parser._actions if action.type not in (None, str, Path) and callable(action.type)]
NUMERIC = [(prefix, action) for prefix, action in TYPED if action.option_strings and getattr(action.type, "kind", action.type) in (int, float)]
BOUNDED = [(p, a) for p, a in NUMERIC if hasattr(a.type, "kind")]
CHOICES = [(prefix, action) for prefix, parser in COMMANDS for action in parser._actions if action.choices and action.option_strings]


def _id(item) -> str:
    prefix, action = item
    return " ".join(prefix) + " " + (action.option_strings[-1] if action.option_strings else action.dest)


def _positionals(parser: argparse.ArgumentParser, folder: Path) -> list[str]:
    """Dummy values for the required positionals (never read: parsing fails first)."""
    values = []
    for action in parser._actions:
        if not action.option_strings and not isinstance(action, argparse._SubParsersAction) and action.nargs not in ("?", "*"):
            values.append(str(folder / f"{action.dest}.in"))
    return values


def _main(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


JUNK = st.one_of(
    st.sampled_from(["", " ", "abc", "nan", "NaN", "-nan", "inf", "-inf", "1e999", "-1e999", "1e-999", "0x10", "1,5", "1.2.3", "--", "½", "١٢", "None", "1_0", "+", "e3", "1e", "9" * 400, "x" * 1000, "\0", "1,2", "1,2,3,4", "2x", "x2", "0x0", "-1x-1", "99999x99999", "nan,0,0", "1,inf,2"]),
    st.text(max_size=12),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**30), 10**30).map(str),
)


def test_commands_were_found():
    names = {prefix[0] for prefix, _ in COMMANDS}
    assert "inspect" in names  # the foundation's command; the rest join as they land


@pytest.mark.skipif(not TYPED, reason="no typed options yet")
@fuzz(300, st.sampled_from(TYPED), JUNK)
def test_type_functions_only_raise_argparse_errors(item, text):
    _, action = item
    try:
        value = action.type(text)
    except (argparse.ArgumentTypeError, ValueError, TypeError):
        return  # argparse reports these as "argument X: invalid value"
    for number in value if isinstance(value, tuple) else (value,):
        if isinstance(number, float):
            assert math.isfinite(number), f"{_id(item)} accepted {text!r} as {value!r}"


test_type_functions_only_raise_argparse_errors_long = test_type_functions_only_raise_argparse_errors.long


def _out_of_range(kind, low, high):
    options = []
    if low is not None:
        options.append(st.floats(low - 1e9, low, exclude_max=True) if kind is float else st.integers(int(low) - 10**9, int(low) - 1))
    if high is not None:
        options.append(st.floats(high, high + 1e9, exclude_min=True) if kind is float else st.integers(int(high) + 1, int(high) + 10**9))
    if kind is int:
        options.append(st.floats(-1e6, 1e6).filter(lambda x: x != int(x)))  # "2.5" is no integer
    options.append(st.sampled_from([math.nan, math.inf, -math.inf]))
    return st.one_of(options)


@pytest.mark.skipif(not BOUNDED, reason="no bounded options yet")
@fuzz(300, st.data())
def test_bounded_options_refuse_out_of_range(data):
    prefix, action = data.draw(st.sampled_from(BOUNDED))
    parse = action.type
    value = data.draw(_out_of_range(parse.kind, parse.low, parse.high))
    with pytest.raises(argparse.ArgumentTypeError):
        parse(repr(value) if isinstance(value, float) else str(value))


test_bounded_options_refuse_out_of_range_long = test_bounded_options_refuse_out_of_range.long


@pytest.mark.parametrize("item", NUMERIC, ids=[_id(i) for i in NUMERIC])
def test_numeric_options_are_bounded(item):
    """A numeric option parsed by plain ``int``/``float`` accepts NaN, inf or any size; it
    should use ``_common.number(low, high, kind)`` so the parser refuses them."""
    _, action = item
    if action.choices is not None:
        return  # argparse refuses anything outside the choices
    assert hasattr(action.type, "kind"), f"{_id(item)} uses {action.type!r}; use _common.number(low, high)"
    assert action.type.kind is float or action.type.high is not None or action.type.low is not None


@pytest.fixture(scope="module")
def quiet_folder(tmp_path_factory):
    return tmp_path_factory.mktemp("cli-fuzz")


@pytest.mark.skipif(not NUMERIC + CHOICES, reason="no numeric options yet")
@fuzz(120, st.data())
def test_bad_values_through_main_exit_2_one_line_nothing_written(quiet_folder, data):
    prefix, action = data.draw(st.sampled_from(NUMERIC + CHOICES))
    parser = dict(COMMANDS)[prefix]
    if action.choices:
        text = data.draw(st.text(min_size=1, max_size=8))
        try:
            assume((action.type or str)(text) not in action.choices)
        except (argparse.ArgumentTypeError, ValueError, TypeError):
            pass
    else:
        kind = getattr(action.type, "kind", action.type)
        text = data.draw(st.one_of(JUNK, _out_of_range(kind, getattr(action.type, "low", None), getattr(action.type, "high", None)).map(str)))
        try:
            value = action.type(text)
            assume(not (isinstance(value, int) or (isinstance(value, float) and math.isfinite(value))))  # a good value would run the command
        except (argparse.ArgumentTypeError, ValueError, TypeError):
            pass
    assume("--" not in text)  # argparse drops a "--" even from "--opt=--" (a Python quirk)
    argv = [*prefix, *_positionals(parser, quiet_folder), f"{action.option_strings[-1]}={text}"]
    if any(a.required and a.option_strings for a in parser._actions) and "-o" not in argv:
        for a in parser._actions:
            if a.required and a.option_strings and a is not action:
                argv.append(f"{a.option_strings[-1]}={quiet_folder / 'out.bin'}")
    code, out, err = _main(argv)
    assert code == 2, (argv, code, err)
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert any(option in err for option in action.option_strings), err  # names the option
    assert os.listdir(quiet_folder) == []


test_bad_values_through_main_exit_2_one_line_nothing_written_long = test_bad_values_through_main_exit_2_one_line_nothing_written.long


# --- bad values that parse, bad files and bad paths: per command, through main ---------

BAD_TYPESETS = sorted(p.name for p in Path(__file__).parent.joinpath("fuzz_corpus").glob("typeset-*.fts") if p.name != "typeset-valid.fts")
VALID_TYPESET = Path(__file__).parent / "fuzz_corpus" / "typeset-valid.fts"
FUR = ["--density", "0.5", "--thickness", "0.5", "--curliness", "0.5", "--shells", "2", "--size", "32", "--fin-height", "2"]

BAD_RUNS = {
    "generate-size-not-power-of-two": ["generate", *FUR[:6], "--size", "100", "-o", "{tmp}/x.fts"],
    "generate-missing-folder": ["generate", *FUR, "-o", "{tmp}/missing/x.fts"],
    "generate-wrong-suffix": ["generate", *FUR, "-o", "{tmp}/x.txt"],
    "generate-output-is-folder": ["generate", *FUR, "-o", "{tmp}"],
    "generate-preset-and-params": ["generate", "--preset", "rabbit", "--density", "0.5", "-o", "{tmp}/x.fts"],
    "generate-missing-params": ["generate", "--density", "0.5", "-o", "{tmp}/x.fts"],
    "inspect-missing": ["inspect", "{tmp}/missing.fts"],
    "inspect-folder": ["inspect", "{tmp}/folder.fts"],
    "inspect-text-as-fts": ["inspect", "{tmp}/text.fts"],
    "inspect-text-as-fo": ["inspect", "{tmp}/text.fo"],
    "inspect-sheet-suffix": ["inspect", VALID_TYPESET, "--sheet", "{tmp}/sheet.jpg"],
    "inspect-sheet-missing-folder": ["inspect", VALID_TYPESET, "--sheet", "{tmp}/missing/sheet.png"],
    "prepare-missing": ["prepare", "{tmp}/missing.obj", "-o", "{tmp}/x.fo"],
    "prepare-text-as-mesh": ["prepare", "{tmp}/text.obj", "-o", "{tmp}/x.fo"],
    "prepare-empty-mesh": ["prepare", "{tmp}/empty.obj", "-o", "{tmp}/x.fo"],
    "prepare-bad-rule": ["prepare", "{tmp}/box.obj", "--type-rule", "y<<=", "-o", "{tmp}/x.fo"],
    "prepare-missing-folder": ["prepare", "{tmp}/box.obj", "-o", "{tmp}/missing/x.fo"],
    "render-missing-typeset": ["render", "--patch", "{tmp}/missing.fts", "-o", "{tmp}/x.png"],
    "render-corrupt-typeset": ["render", "--patch", "{tmp}/text.fts", "-o", "{tmp}/x.png"],
    "render-view-into-skin": ["render", "--patch", VALID_TYPESET, "--view", "0,0,-1", "-o", "{tmp}/x.png"],
    "render-zero-light": ["render", "--patch", VALID_TYPESET, "--light", "0,0,0", "-o", "{tmp}/x.png"],
    "render-four-types": ["render", "{tmp}/box.fo", "--types", VALID_TYPESET, VALID_TYPESET, VALID_TYPESET, VALID_TYPESET, "-o", "{tmp}/x.png"],
    "render-missing-model": ["render", "{tmp}/missing.fo", "--types", VALID_TYPESET, "-o", "{tmp}/x.png"],
    "view-missing-model": ["view", "{tmp}/missing.fo", "--types", VALID_TYPESET],
    "bend-empty-range": ["bend", "--range", "1", "0"],
}


@pytest.fixture
def bad_inputs(tmp_path):
    """Inputs the cases read; everything else in the folder is output (none expected)."""
    import trimesh

    (tmp_path / "folder.fts").mkdir()
    for name in ("text.fts", "text.fo", "text.obj"):
        (tmp_path / name).write_text("hello, not a furfit file\n")
    (tmp_path / "empty.obj").write_text("")
    (tmp_path / "box.obj").write_text(trimesh.exchange.obj.export_obj(trimesh.creation.box()))
    from furfit.model import prepare_mesh, save_fo

    save_fo(prepare_mesh(trimesh.creation.box())[0], tmp_path / "box.fo")
    return tmp_path, set(tmp_path.iterdir())


def _outputs(folder: Path, inputs: set) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p not in inputs)


@pytest.mark.parametrize("case", sorted(BAD_RUNS))
def test_bad_runs_exit_2_one_line_nothing_written(bad_inputs, case):
    folder, inputs = bad_inputs
    argv = [str(a).format(tmp=folder) for a in BAD_RUNS[case]]
    if argv[0] not in dict(COMMANDS) and (argv[0],) not in dict(COMMANDS):
        pytest.skip(f"`furfit {argv[0]}` is not in this checkout yet")
    code, out, err = _main(argv)
    assert code == 2, (code, err)
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert _outputs(folder, inputs) == []


@pytest.mark.parametrize("name", BAD_TYPESETS)
def test_corpus_typesets_through_inspect(tmp_path, name):
    path = Path(__file__).parent / "fuzz_corpus" / name
    code, out, err = _main(["inspect", str(path), "--sheet", str(tmp_path / "sheet.png")])
    assert code == 2 and err.count("\n") == 1 and name in err, err
    assert list(tmp_path.iterdir()) == []


STDERR_CHILD = """
import contextlib, io, json, sys
from furfit._cli import main
results = []
for argv in json.loads(sys.argv[1]):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    results.append((argv, code, err.getvalue()))
print(json.dumps(results))
"""


def _outside_pytest(cases: list[list[str]]) -> list:
    """Run ``main`` on each argv in one child interpreter: pytest captures warnings, so
    only there do Python warnings reach stderr as a user would see them."""
    import json
    import subprocess
    import sys

    child = subprocess.run([sys.executable, "-c", STDERR_CHILD, json.dumps(cases)], cwd=Path(__file__).parent.parent, capture_output=True, text=True, timeout=300)
    assert child.returncode == 0, child.stderr
    return json.loads(child.stdout)


def test_stderr_is_one_line_outside_pytest(bad_inputs):
    folder, _ = bad_inputs
    lines = (folder / "box.fo").read_text().splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("v "))
    fields = lines[first].split()
    lines[first] = " ".join([fields[0], "1e300", *fields[2:]])  # finite, but beyond float32
    (folder / "far.fo").write_text("\n".join(lines))
    cases = [[str(a).format(tmp=folder) for a in argv] for argv in BAD_RUNS.values() if argv[0] != "bend"]
    cases.append(["inspect", str(folder / "far.fo")])
    for argv, code, err in _outside_pytest(cases):
        assert code == 2 and err.count("\n") == 1, (argv, err)


def test_undecodable_mesh_message_names_the_problem(tmp_path):
    path = tmp_path / "junk.obj"
    path.write_bytes(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n\xff\xfe\n")
    code, out, err = _main(["prepare", str(path), "-o", str(tmp_path / "x.fo")])
    assert code == 2 and "junk.obj" in err
    assert "No module named" not in err, err


def test_version(capsys):
    import furfit

    assert main(["--version"]) == 0
    assert capsys.readouterr().out == f"furfit {furfit.__version__}\n"


def test_long_numbers_are_not_echoed_whole(tmp_path, capsys):
    """Issue 21: a 300-digit value came back whole in the one-line error."""
    assert main(["generate", "--density", "0." + "9" * 300 + "x", "-o", str(tmp_path / "a.fts")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "9" * 30 not in err and "(300 digits)" in err, err
