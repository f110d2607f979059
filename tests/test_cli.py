"""The command-line shell: listing, bad input, and exit codes that survive OMPL's teardown crash."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

from mpigen.cli import COMMANDS, build_parser


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mpigen", *args], capture_output=True, text=True, timeout=120)


def test_help_lists_exactly_the_commands_that_exist():
    out = _run("--help")
    assert out.returncode == 0
    for name, (module, _) in COMMANDS.items():
        exists = importlib.util.find_spec(module.rsplit(".", 1)[0]) is not None and _spec(module)
        assert (name in out.stdout) == exists, (name, exists)


def _spec(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


def test_unknown_command_exits_2_with_one_line():
    out = _run("no-such-command")
    assert out.returncode == 2
    assert "invalid choice" in out.stderr


def test_exit_code_survives_ompl_teardown():
    # A process that imported ompl 1.7.0 crashes at teardown unless it leaves via os._exit.
    code = "import ompl.base, ompl.geometric; from mpigen.cli import entry; entry(['--version'])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "mpigen" in out.stdout
    code = "import ompl.base; from mpigen.cli import entry; entry(['nope'])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2


def test_generate_leaves_without_the_interpreter_teardown_and_keeps_its_exit_code(tmp_path):
    # `generate` declares EXIT_WITHOUT_TEARDOWN: atexit handlers (the teardown's first step) never
    # run, while a command without it (stats) tears down as usual; both keep their exit code
    probe = "import atexit; atexit.register(print, 'TEARDOWN'); from mpigen.cli import entry; entry({argv!r})"
    gen = subprocess.run([sys.executable, "-c", probe.format(argv=["generate", "--config", str(tmp_path / "no.yaml")])],
                         capture_output=True, text=True, timeout=120)
    assert gen.returncode == 2, gen.stderr
    assert gen.stderr.count("\n") == 1 and "TEARDOWN" not in gen.stdout
    stats = subprocess.run([sys.executable, "-c", probe.format(argv=["stats", str(tmp_path / "none")])],
                           capture_output=True, text=True, timeout=120)
    assert stats.returncode == 2, stats.stderr
    assert "TEARDOWN" in stats.stdout


def test_main_returns_the_code_in_process_even_after_ompl_was_imported():
    import ompl.base  # noqa: F401  (the process keeps running: only entry() leaves via os._exit)

    from mpigen.cli import main

    assert main(["nope"]) == 2
    assert main([]) == 0


def test_parser_builds():
    parser, modules = build_parser()
    assert parser.prog == "mpigen"


def test_a_named_command_imports_only_its_own_module():
    # `mpigen generate ...` parsed with every command's module imported torch (training/), ≈ 3 CPU-s
    # of every job's driver; a command line naming a command imports that command's module only
    code = ("import sys; from mpigen.cli import build_parser, _named_command; "
            "parser, modules = build_parser(_named_command(['generate', '--num-problems', '8'])); "
            "parser.parse_args(['generate', '--num-problems', '8']); "
            "print(sorted(modules), 'torch' in sys.modules, 'training' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["['generate']", "False", "False"]
    assert _named_command_of(["--no-such-flag"]) is None and _named_command_of(["gen"]) is None


def _named_command_of(argv):
    from mpigen.cli import _named_command

    return _named_command(argv)
