"""The command line's shared behaviour: log lines and a command's progress bar share the terminal."""

import logging
import sys
import types

from sharedgrasp import cli


def _command_logging_under_a_bar() -> types.ModuleType:
    """A command module whose ``main`` logs a line while its progress bar is drawn."""
    module = types.ModuleType("fake_bar_command")

    def add_arguments(parser):
        pass

    def main(args):
        from tqdm import tqdm

        with tqdm(total=4, desc="work", file=sys.stderr, mininterval=0) as bar:
            bar.update(2)
            logging.getLogger("sharedgrasp.fake").info("halfway there")
            bar.update(2)
        return 0

    module.add_arguments, module.main = add_arguments, main
    return module


def test_log_lines_go_above_the_progress_bar(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "fake_bar_command", _command_logging_under_a_bar())
    monkeypatch.setattr(cli, "COMMANDS", {"fake": ("fake_bar_command", "a command with a bar")})
    # pytest's own log capture keeps basicConfig from adding the console handler; add it here.
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    monkeypatch.setattr(root, "handlers", [*root.handlers, handler])
    monkeypatch.setattr(root, "level", logging.INFO)

    assert cli.main(["fake"]) == 0

    err = capsys.readouterr().err
    # The bar is redrawn with carriage returns; the log line is a segment of its own, not glued
    # onto the bar's text (which is what a plain handler writing under the bar produces).
    segments = [s.strip() for s in err.replace("\r", "\n").split("\n")]
    assert "INFO sharedgrasp.fake: halfway there" in segments
    assert any(s.startswith("work: 100%") for s in segments)
