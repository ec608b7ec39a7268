import subprocess
import sys

import pytest

from glassgauge import __version__
from glassgauge.cli import _SUBCOMMANDS, build_parser, main


def test_help_lists_program(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    assert "glassgauge" in capsys.readouterr().out


def test_version(capsys):
    with pytest.raises(SystemExit):
        main(["--version"])
    assert __version__ in capsys.readouterr().out


def test_console_entry_point_runs():
    out = subprocess.run(
        [sys.executable, "-m", "glassgauge", "--version"], capture_output=True, text=True, check=True
    )
    assert __version__ in out.stdout


def test_top_level_help_imports_no_subcommand_module():
    # The listing comes from the table in glassgauge.cli: no command's module (nor torch) is loaded for it.
    code = (
        "import sys\n"
        "from glassgauge.cli import main\n"
        "try:\n"
        "    main(['--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "heavy = ('glassgauge.cli.', 'glassgauge.pipeline')\n"
        "loaded = sorted(m for m in sys.modules if m == 'torch' or m.startswith(heavy))\n"
        "print('LOADED', loaded)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "LOADED []" in out
    assert all(name in out for name in _SUBCOMMANDS)


@pytest.mark.parametrize("name", list(_SUBCOMMANDS))
def test_every_listed_command_registers_its_own_parser(name):
    parser = build_parser(name)
    sub = next(a for a in parser._subparsers._group_actions if a.dest == "command").choices[name]
    # A listed-only placeholder has no description: the module registered a parser of exactly this name.
    assert sub.description, f"{name}: its module does not register a parser of that name"


def test_options_after_a_global_flag_reach_the_command(capsys):
    # "--debug" before the command still loads the command's own options.
    assert main(["--debug", "materials", "--json"]) == 0
    assert '"name"' in capsys.readouterr().out


def test_unknown_command_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["no-such-command"])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err
