"""perception_nodes/cli.py: an instant --help (neither torch nor rclpy imported), no command left out silently."""
from __future__ import annotations

import subprocess
import sys

import pytest

from perception_nodes import cli

HELP_PROBE = """
import sys
from perception_nodes import cli
for argv in (["--help"], ["eval", "--help"], ["train", "--help"], ["bench", "--help"], ["run", "--help"]):
    try:
        cli.main(argv)
    except SystemExit:
        pass
print(sorted(name for name in ("torch", "rclpy", "cv2") if name in sys.modules))
"""


def test_help_imports_neither_torch_nor_rclpy() -> None:
    run = subprocess.run([sys.executable, "-c", HELP_PROBE], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip().splitlines()[-1] == "[]", run.stdout[-500:]
    assert "live" in run.stdout and "segmentation" in run.stdout  # the commands are all there


def test_a_command_module_that_fails_to_import_is_an_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cli, "COMMAND_MODULES", (*cli.COMMAND_MODULES, "perception_nodes.commands.no_such_module"))
    with pytest.raises(ModuleNotFoundError, match="no_such_module"):
        cli.build_parser()


def test_train_sgdepth_hands_its_arguments_to_the_script(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit):
        cli.main(["train", "sgdepth", "--help"])
    assert "--wide-world" in capsys.readouterr().out  # the script's own options


def test_the_architecture_document_lists_every_command_module() -> None:
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "ARCHITECTURE.md").read_text()
    listed = text[text.index("  commands/"):text.index("test/ ")]
    missing = [m for m in cli.COMMAND_MODULES if m.rsplit(".", 1)[1] not in listed]
    assert not missing, f"docs/ARCHITECTURE.md's commands/ entry does not name {missing}"
