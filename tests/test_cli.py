import subprocess
import sys

import pytest

from glassgauge import __version__
from glassgauge.cli import main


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
