"""README.md's commands are the ones CI runs, and they pin the CPU build of torch."""
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]


def readme_commands():
    text = (ROOT / "README.md").read_text()
    return re.findall(r"```bash\n(.*?)\n```", text, flags=re.S)


def test_readme_test_command_matches_ci():
    ci = (ROOT / ".ci" / "run").read_text()
    ci_install = [l for l in ci.splitlines() if l.startswith("pip install")][0]
    ci_test = [l for l in ci.splitlines() if l.startswith("python -m pytest")][0]
    test_cmd = [c for c in readme_commands() if "pytest" in c][0]
    assert ci_install in test_cmd and ci_test in test_cmd


def test_install_pins_cpu_torch_and_project_caps_it():
    for cmd in readme_commands():
        if "pip install" in cmd:
            assert '"torch==2.13.0"' in cmd
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert re.search(r'"torch>=[\d.]+,<2\.14"', pyproject)


def test_main_job_script_exists():
    main_cmd = [c for c in readme_commands() if "examples/" in c][0]
    script = re.search(r"python (examples/\S+\.py)", main_cmd).group(1)
    assert (ROOT / script).is_file()
