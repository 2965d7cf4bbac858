"""The README stays true: its set-up commands are what CI runs, and its configuration reference is current."""
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _setup_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    first = text.split("## Set-up: two commands", 1)[1].split("\n## ", 1)[0]
    return [b.strip() for b in re.findall(r"```bash\n(.*?)```", first, flags=re.S)]


def test_readme_has_two_setup_commands_and_ci_runs_them():
    cmds = _setup_commands()
    assert len(cmds) == 2
    demo, tests = cmds
    ci = (ROOT / ".ci" / "run").read_text()
    assert tests in ci
    assert "skinav_graph demo --out demo_out" in demo and "skinav_graph demo --out demo_out" in ci
    assert 'pip install -e ".[all]"' in demo and 'pip install -q -e ".[all]"' in ci


def test_configuration_reference_is_in_sync():
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "gen_config_reference.py"), "--check"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
