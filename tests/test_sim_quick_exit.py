"""``rwdither sim`` from the command line ends its process as soon as the command returns
(``tools.cli._quick_exit``: the atexit handlers run, stdout and stderr flushed, the interpreter's
teardown skipped), with the command's exit code and its whole output; in-process callers of
``cli.main(argv)`` get the code back."""
from __future__ import annotations

import json
import subprocess
import sys

from rwdither.ground.logs import read_log

SIM = ["sim", "--case", "offset", "--set", "scenario.duration_s=20", "--no-plots", "--json"]


def _python(code: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120)


def test_quick_exit_runs_the_atexit_handlers_flushes_and_ends_with_the_code():
    p = _python("import atexit, sys\nfrom rwdither.tools import cli\n"
                "atexit.register(lambda: print('atexit ran'))\n"
                "print('partial line', end='')\nprint('to stderr', file=sys.stderr, end='')\n"
                "cli._quick_exit(3)\nprint('after')\n")
    assert p.returncode == 3, p.stderr
    assert p.stdout == "partial lineatexit ran\n" and p.stderr == "to stderr"


def test_sim_from_the_command_line_ends_the_process_when_it_returns(tmp_path):
    code = ("import sys\nfrom rwdither.tools import cli\nsys.argv = ['rwdither', *sys.argv[1:]]\n"
            "rc = cli.main()\nprint('main returned', rc)\n")
    p = _python(code, *SIM, "--out", str(tmp_path / "out"))
    assert p.returncode == 0, p.stderr
    assert "main returned" not in p.stdout
    doc = json.loads(p.stdout)                     # the whole JSON document, flushed
    assert doc["logs"] == [str(tmp_path / "out" / "offset.log.csv")]
    assert read_log(tmp_path / "out" / "offset.log.csv", allow_truncated=False).n_records == 100


def test_sim_in_process_or_beside_a_running_thread_returns_its_code(tmp_path):
    # a thread of the caller's own still running: the interpreter's usual end (it waits for it)
    code = ("import sys, threading\nfrom rwdither.tools import cli\nsys.argv = ['rwdither', *sys.argv[1:]]\n"
            "go = threading.Event()\nt = threading.Thread(target=go.wait)\nt.start()\n"
            "rc = cli.main()\ngo.set()\nprint('main returned', rc)\n"
            "print('in process', cli.main(sys.argv[1:]))\n")
    p = _python(code, *SIM, "--out", str(tmp_path / "out"))
    assert p.returncode == 0, p.stderr
    assert "main returned 0" in p.stdout and "in process 0" in p.stdout
