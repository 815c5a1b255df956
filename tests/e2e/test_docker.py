"""docker/Dockerfile and docker/compose.yaml, checked without a Docker engine.

The image is meant to be the Makefile's install minus the dev extras, running ``pihr serve``.
These tests read both files as text (a small parser for each; PyYAML is not a dependency) and
hold them against the repo: the paths they copy exist and are not ignored, the command parses
with the real ``pihr`` argument parser and names a scene the image contains, and the health
check, EXPOSE, ``--port`` and the compose port mapping agree.
"""

from __future__ import annotations

import json
import posixpath
import re
import subprocess
import sys
import tomllib
import urllib.parse
from pathlib import Path

import pytest

from tests.support import REPO

DOCKERFILE = REPO / "docker" / "Dockerfile"
COMPOSE = REPO / "docker" / "compose.yaml"
DOCKERIGNORE = REPO / ".dockerignore"
PYPROJECT = REPO / "pyproject.toml"


# --------------------------------------------------------------------------- Dockerfile


def parse_dockerfile(text: str) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) in order; continuation lines joined, comments dropped."""
    out: list[tuple[str, str]] = []
    pending = ""
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):  # comments may sit inside a continuation too
            continue
        if line.endswith("\\"):
            pending += line[:-1].strip() + " "
            continue
        line = pending + line
        pending = ""
        instr, _, rest = line.partition(" ")
        out.append((instr.upper(), rest.strip()))
    assert not pending, "Dockerfile ends inside a line continuation"
    return out


def exec_form(args: str, what: str) -> list[str]:
    """The JSON (exec) form of CMD/ENTRYPOINT/HEALTHCHECK CMD; the shell form is refused."""
    assert args.startswith("["), f"{what} must use the JSON exec form, got {args!r}"
    value = json.loads(args)
    assert isinstance(value, list) and value and all(isinstance(v, str) for v in value), what
    return value


class Image:
    """What the Dockerfile says about the image, with COPY destinations made absolute."""

    def __init__(self, text: str) -> None:
        self.instructions = parse_dockerfile(text)
        self.froms = [a for i, a in self.instructions if i == "FROM"]
        self.copies: list[tuple[int, list[str], str, bool]] = []  # (index, sources, dest, dest is a dir)
        self.entrypoint: list[str] = []
        self.cmd: list[str] = []
        self.expose: list[int] = []
        self.healthcheck: str | None = None
        self.users: list[tuple[int, str]] = []
        self.runs: list[tuple[int, str]] = []
        workdir = "/"
        for n, (instr, args) in enumerate(self.instructions):
            if instr == "WORKDIR":
                workdir = posixpath.join(workdir, args)
            elif instr in ("COPY", "ADD"):
                words = args.split()
                assert not any(w.startswith("--from") for w in words), "multi-stage COPY --from is not expected"
                words = [w for w in words if not w.startswith("--")]
                assert instr == "COPY", "use COPY, not ADD"
                assert len(words) >= 2, f"COPY {args!r}"
                *sources, dest = words
                is_dir = dest.endswith("/") or len(sources) > 1
                dest = posixpath.normpath(posixpath.join(workdir, dest))
                self.copies.append((n, sources, dest, is_dir))
            elif instr == "ENTRYPOINT":
                self.entrypoint = exec_form(args, "ENTRYPOINT")
            elif instr == "CMD":
                self.cmd = exec_form(args, "CMD")
            elif instr == "EXPOSE":
                self.expose += [int(p.split("/")[0]) for p in args.split()]
            elif instr == "HEALTHCHECK":
                self.healthcheck = args
            elif instr == "USER":
                self.users.append((n, args))
            elif instr == "RUN":
                self.runs.append((n, args))
        self.workdir = workdir

    def command(self, override: list[str] | None = None) -> list[str]:
        """What the container runs; a compose ``command`` replaces CMD, not ENTRYPOINT."""
        return self.entrypoint + (self.cmd if override is None else override)

    def repo_path(self, image_path: str) -> Path | None:
        """The repo file that ends up at ``image_path`` (relative to WORKDIR), if a COPY puts one there."""
        path = posixpath.normpath(posixpath.join(self.workdir, image_path))
        for _, sources, dest, is_dir in reversed(self.copies):  # a later COPY wins
            for src in sources:
                local = REPO / src
                if local.is_dir():  # a directory's contents go into dest
                    if path == dest or path.startswith(dest.rstrip("/") + "/"):
                        candidate = local / posixpath.relpath(path, dest)
                        if candidate.exists():
                            return candidate
                else:
                    target = posixpath.join(dest, posixpath.basename(src.rstrip("/"))) if is_dir else dest
                    if path == target:
                        return local
        return None


@pytest.fixture(scope="module")
def image() -> Image:
    return Image(DOCKERFILE.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def pyproject() -> dict:
    return tomllib.loads(PYPROJECT.read_text(encoding="utf-8"))


# --------------------------------------------------------------------------- compose.yaml


def _scalar(text: str):
    text = text.strip()
    if not text:
        return None
    if text[0] in '[{"':  # flow collections and double-quoted strings must be valid JSON
        try:
            value, end = json.JSONDecoder().raw_decode(text)
        except json.JSONDecodeError as e:
            raise AssertionError(f"write flow collections in compose.yaml as JSON: {text!r} ({e})")
        rest = text[end:].strip()
        assert not rest or rest.startswith("#"), f"trailing text after {text!r}"
        return value
    if text[0] == "'":
        end = text.index("'", 1)
        rest = text[end + 1:].strip()
        assert not rest or rest.startswith("#"), f"trailing text after {text!r}"
        return text[1:end]
    text = re.split(r"\s+#", text, maxsplit=1)[0].strip()
    assert not text.startswith(("&", "*", "!", "|", ">")), f"YAML feature not supported here: {text!r}"
    if re.fullmatch(r"-?\d+", text):
        return int(text)
    return {"true": True, "false": False, "null": None, "~": None}.get(text, text)


def parse_yaml_subset(text: str):
    """Block mappings and lists of scalars or JSON-style flow collections: enough for compose.yaml.

    Anything outside that subset fails loudly rather than being misread."""
    lines: list[list] = []
    for raw in text.splitlines():
        assert "\t" not in raw[: len(raw) - len(raw.lstrip())], "tabs in indentation"
        stripped = raw.strip()
        if not stripped or stripped.startswith("#") or stripped == "---":
            continue
        lines.append([len(raw) - len(raw.lstrip(" ")), stripped])

    def block(i: int, indent: int):
        if lines[i][1].startswith("- ") or lines[i][1] == "-":
            items = []
            while i < len(lines) and lines[i][0] == indent and (lines[i][1].startswith("- ") or lines[i][1] == "-"):
                content = lines[i][1][1:].strip()
                if re.match(r"^[\w.-]+:(\s|$)", content):  # "- key: value": a mapping item
                    lines[i] = [indent + 2, content]
                    value, i = block(i, indent + 2)
                else:
                    value, i = _scalar(content), i + 1
                items.append(value)
            return items, i
        mapping: dict = {}
        while i < len(lines) and lines[i][0] == indent:
            m = re.match(r'^("[^"]*"|[^\s:][^:]*?):(\s+(.*))?$', lines[i][1])
            assert m, f"cannot read compose line {lines[i][1]!r}"
            key = m.group(1).strip('"')
            assert key not in mapping, f"duplicate key {key!r}"
            rest = m.group(3) or ""
            i += 1
            if rest.strip() and not rest.strip().startswith("#"):
                mapping[key] = _scalar(rest)
            elif i < len(lines) and (lines[i][0] > indent or (lines[i][0] == indent and lines[i][1].startswith("-"))):
                mapping[key], i = block(i, lines[i][0])
            else:
                mapping[key] = None
        return mapping, i

    if not lines:
        return None
    value, i = block(0, lines[0][0])
    assert i == len(lines), f"cannot read compose line {lines[i][1]!r} (indentation?)"
    return value


@pytest.fixture(scope="module")
def compose() -> dict:
    text = COMPOSE.read_text(encoding="utf-8")
    doc = parse_yaml_subset(text)
    try:
        import yaml
    except ImportError:
        pass
    else:  # where PyYAML is around, the subset parser must agree with it
        assert doc == yaml.safe_load(text)
    return doc


@pytest.fixture(scope="module")
def service(compose) -> dict:
    services = compose["services"]
    assert len(services) == 1, f"expected one service, got {sorted(services)}"
    return next(iter(services.values()))


def compose_command(service: dict) -> list[str] | None:
    command = service.get("command")
    if command is None:
        return None
    assert isinstance(command, list) and all(isinstance(c, str) for c in command), \
        "compose command must be a list (exec form), not a string"
    return command


# --------------------------------------------------------------------------- .dockerignore


def dockerignore_patterns() -> list[tuple[bool, re.Pattern]]:
    out = []
    for raw in DOCKERIGNORE.read_text(encoding="utf-8").splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        keep = line.startswith("!")
        pattern = posixpath.normpath(line.lstrip("!").strip().strip("/"))
        rx = ""
        i = 0
        while i < len(pattern):
            if pattern.startswith("**/", i):
                rx, i = rx + "(?:.*/)?", i + 3
            elif pattern.startswith("**", i):
                rx, i = rx + ".*", i + 2
            elif pattern[i] == "*":
                rx, i = rx + "[^/]*", i + 1
            elif pattern[i] == "?":
                rx, i = rx + "[^/]", i + 1
            else:
                rx, i = rx + re.escape(pattern[i]), i + 1
        out.append((keep, re.compile(rx + r"\Z")))
    return out


def ignored(path: str, patterns) -> bool:
    """Whether the build context leaves ``path`` out (a directory that is left out takes its contents)."""
    parts = path.strip("/").split("/")
    for depth in range(1, len(parts) + 1):
        prefix = "/".join(parts[:depth])
        verdict = None
        for keep, rx in patterns:  # the last matching line wins
            if rx.match(prefix):
                verdict = not keep
        if verdict:
            return True
    return False


# --------------------------------------------------------------------------- the tests


def test_base_image_is_python_311_slim(image, pyproject):
    assert len(image.froms) == 1, f"one stage expected, got FROM {image.froms}"
    base = image.froms[0].split()[0]
    assert re.fullmatch(r"python:3\.11(\.\d+)?-slim(-\w+)?", base), base
    from packaging.specifiers import SpecifierSet
    version = base.split(":")[1].split("-")[0]
    assert SpecifierSet(pyproject["project"]["requires-python"]).contains(version + (".0" if version.count(".") == 1 else ""))


def test_copied_paths_exist_and_are_in_the_build_context(image):
    patterns = dockerignore_patterns()
    assert image.copies, "the Dockerfile copies nothing"
    for _, sources, dest, _ in image.copies:
        for src in sources:
            assert not any(c in src for c in "*?["), f"COPY {src}: name the paths, no globs"
            assert (REPO / src).exists(), f"COPY {src} -> {dest}: {src} is not in the repo"
            assert not ignored(src, patterns), f"COPY {src}: .dockerignore leaves it out of the build context"
            if (REPO / src).is_dir():
                files = [p for p in (REPO / src).rglob("*.py")] + [p for p in (REPO / src).rglob("*.toml")]
                kept = [p for p in files if not ignored(p.relative_to(REPO).as_posix(), patterns)]
                assert not files or kept, f"COPY {src}: .dockerignore leaves out every file in it"


def test_dockerignore_keeps_local_debris_out():
    patterns = dockerignore_patterns()
    for path in (".git/HEAD", ".venv/bin/python", "runs/demo.json", "pihr.egg-info/PKG-INFO",
                 "server/__pycache__/cli.cpython-311.pyc", "server/engine/__pycache__/x.pyc",
                 ".pytest_cache/README.md"):
        assert ignored(path, patterns), f"{path} would be sent in the build context"
    for path in ("pyproject.toml", "README.md", "server/cli/serve.py", "config/scenes/chess.toml", "protocol/messages.py"):
        assert not ignored(path, patterns), f"{path} is left out of the build context"


def test_everything_the_install_needs_is_copied_before_pip(image, pyproject):
    installs = [(n, args) for n, args in image.runs if re.search(r"\bpip3?\s+install\b", args)]
    assert len(installs) == 1, f"one pip install expected, got {installs}"
    n_install, line = installs[0]
    words = line.split()
    target = words[words.index("install") + 1:]
    assert "--no-cache-dir" in target, line
    assert not {"-e", "--editable"} & set(target), f"the image installs the project, not editable: {line}"
    assert "." in target, f"pip must install the project '.': {line}"
    assert not [w for w in target if "[" in w or w in ("-r", "--requirement")], f"no extras or requirement files: {line}"
    assert image.workdir.startswith("/") and image.workdir != "/", "set a WORKDIR for the project"

    copied_before = {posixpath.normpath(s.rstrip("/")) for n, sources, _, _ in image.copies if n < n_install
                     for s in sources}
    needed = {"pyproject.toml"}
    readme = pyproject["project"].get("readme")
    if isinstance(readme, str):
        needed.add(readme)
    folders = pyproject["tool"]["setuptools"]["package-dir"]  # pihr.NAME → the folder it is installed from
    packages = {d for d in folders.values() if (REPO / d / "__init__.py").is_file()}
    assert packages == set(folders.values()), f"package folders without __init__.py: {folders}"
    needed |= packages
    assert needed <= copied_before, f"copy {sorted(needed - copied_before)} before `pip install .`"
    for name in needed:  # and into the directory pip installs from
        assert image.repo_path(name) == REPO / name, f"{name} is not at {image.workdir}/{name} in the image"


def test_runs_as_a_non_root_user_after_the_install(image):
    assert image.users, "the image runs as root: add USER"
    n_user, user = image.users[-1]
    assert user.split(":")[0] not in ("root", "0"), user
    n_install = next(n for n, args in image.runs if "pip" in args and "install" in args)
    assert n_user > n_install, "pip install must run before USER (as root, into the system site-packages)"


def serve_argv(image, service) -> list[str]:
    command = image.command(compose_command(service))
    assert command, "the image has no CMD/ENTRYPOINT"
    assert command[0] == "pihr", f"the container must run pihr, got {command}"
    assert command[1:2] == ["serve"], f"the container must run `pihr serve`, got {command}"
    return command[1:]


@pytest.fixture(scope="module")
def serve_args(image, service, pyproject):
    """The container's command, parsed by the real ``pihr`` parser (serve's ``run`` is stubbed out)."""
    import importlib

    scripts = pyproject["project"].get("scripts", {})
    assert "pihr" in scripts, "pihr is not a console script in [project.scripts]"
    module_name, _, func_name = scripts["pihr"].partition(":")
    module = importlib.import_module(module_name)
    entry = getattr(module, func_name)
    argv = serve_argv(image, service)
    seen = []
    mp = pytest.MonkeyPatch()
    mp.setenv("PIHR_NO_MALLOC_TUNING", "1")
    import pihr.server.cli.serve as serve

    mp.setattr(serve, "run", lambda args: seen.append(args) or 0)
    try:
        code = entry(argv)
    except SystemExit as e:
        pytest.fail(f"`pihr {' '.join(argv)}` does not parse (exit {e.code})")
    finally:
        mp.undo()
    assert code == 0 and len(seen) == 1, f"`pihr {' '.join(argv)}` did not reach the serve command"
    return seen[0]


def test_command_options_are_those_of_pihr_serve(image, service):
    argv = serve_argv(image, service)
    out = subprocess.run([sys.executable, "-m", "pihr.server.cli", "serve", "--help"], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    known = set(re.findall(r"--[\w-]+", out.stdout))
    for word in argv:
        if word.startswith("--"):
            assert word.split("=")[0] in known, f"{word} is not an option of `pihr serve`: {sorted(known)}"


def test_command_parses_and_listens_on_all_interfaces(serve_args, image):
    assert serve_args.host == "0.0.0.0", "inside the container the server must listen on 0.0.0.0"
    assert image.expose == [serve_args.port], f"EXPOSE {image.expose} but --port {serve_args.port}"


def image_scene(serve_args, image) -> Path:
    """The scene file the container serves: a shipped scene named by --scene is package data of the
    install (config/, copied before pip), another a file the image copies."""
    scene = Path(serve_args.scene)
    if scene.is_absolute():
        assert scene.is_relative_to(REPO / "config"), f"--scene {scene} is neither shipped nor in the image"
        assert image.repo_path("config") == REPO / "config", "config/ (the shipped scenes) is not in the image"
        return scene
    local = image.repo_path(scene.as_posix())
    assert local is not None and local.is_file(), \
        f"--scene {scene}: no COPY puts a repo file at {posixpath.join(image.workdir, scene.as_posix())}"
    return local


def test_command_scene_is_in_the_image_and_loads(serve_args, image):
    from pihr.server.scenes.scene_file import load_scene

    local = image_scene(serve_args, image)
    spec = load_scene(local)
    assert spec.users, f"{local} has no users"


def test_session_log_goes_to_the_data_volume(serve_args, image, service, compose):
    db = serve_args.db
    assert db is not None and Path(db).is_absolute(), f"--db must be an absolute path in the container, got {db}"
    data_dir = Path(db).parent.as_posix()
    mounts = {}
    for v in service.get("volumes") or []:
        if isinstance(v, str):
            source, target = v.split(":")[:2]
        else:
            source, target = v.get("source"), v["target"]
        mounts[target] = source
    assert data_dir in mounts, f"--db {db}: compose mounts nothing at {data_dir} ({mounts})"
    source = mounts[data_dir]
    assert source and not source.startswith((".", "/", "~")), f"{data_dir} should be a named volume, not {source}"
    assert source in (compose.get("volumes") or {}), f"volume {source} is not declared under top-level volumes"
    # the non-root user must be able to write there: the image creates the directory for it
    user = image.users[-1][1].split(":")[0]
    assert any(data_dir in args and "chown" in args and user in args for _, args in image.runs), \
        f"create {data_dir} owned by {user} in the image (a new named volume copies that owner)"


def test_healthcheck_fetches_health_on_the_served_port(image, serve_args):
    assert image.healthcheck, "no HEALTHCHECK"
    m = re.fullmatch(r"((?:--[\w-]+=\S+\s+)*)CMD\s+(.*)", image.healthcheck)
    assert m, f"HEALTHCHECK [options] CMD [...] expected, got {image.healthcheck!r}"
    check = exec_form(m.group(2), "HEALTHCHECK CMD")
    assert check[0] in ("python", "python3") and check[1] == "-c", \
        f"the slim image has no curl or wget: use python -c with urllib, got {check}"
    code = check[2]
    compile(code, "<healthcheck>", "exec")
    assert "urllib.request" in code, code
    urls = re.findall(r"https?://[^'\"\s]+", code)
    assert len(urls) == 1, code
    url = urllib.parse.urlsplit(urls[0])
    assert url.hostname in ("127.0.0.1", "localhost"), url
    assert url.port == serve_args.port and [url.port] == image.expose, \
        f"health check on port {url.port}, --port {serve_args.port}, EXPOSE {image.expose}"

    from pihr.server.net.app import create_app
    from pihr.server.scenes.scene_file import load_scene
    from pihr.server.sync.build import build_sync

    spec = load_scene(image_scene(serve_args, image))
    sync, _ = build_sync(spec, serve_args.method, serve_args.strategy, "free")
    paths = {getattr(r, "path", None) for r in create_app(sync).routes}
    assert url.path in paths, f"the app has no route {url.path}"


def test_compose_publishes_on_loopback_only(service, image, serve_args):
    ports = service.get("ports")
    assert ports, "compose publishes no port"
    for p in ports:
        if isinstance(p, str):
            parts = p.split(":")
            assert len(parts) == 3, f"{p!r}: give the host address, 127.0.0.1:HOST:CONTAINER"
            host_ip, _, container = parts
        else:
            host_ip, container = p.get("host_ip"), p["target"]
        assert host_ip == "127.0.0.1", f"{p!r} publishes beyond the host's loopback"
        assert int(str(container).split("/")[0]) == serve_args.port, f"{p!r} does not map to --port {serve_args.port}"
        assert int(str(container).split("/")[0]) in image.expose
    assert service.get("network_mode") != "host"


def test_compose_builds_this_dockerfile_and_restarts(service):
    build = service["build"]
    context = (COMPOSE.parent / build["context"]).resolve()
    assert context == REPO, f"build context {context} is not the repo root"
    assert (context / build["dockerfile"]).resolve() == DOCKERFILE
    assert (context / ".dockerignore").resolve() == DOCKERIGNORE
    assert service.get("restart") == "unless-stopped"


def test_yaml_subset_parser():
    doc = parse_yaml_subset(
        "# c\nservices:\n  a:\n    command: [\"pihr\", \"serve\"]  # x\n    ports:\n      - \"127.0.0.1:1:1\"\n"
        "      - target: 2\n        host_ip: 127.0.0.1\n    restart: unless-stopped\nvolumes:\n  d:\n")
    assert doc == {"services": {"a": {"command": ["pihr", "serve"],
                                      "ports": ["127.0.0.1:1:1", {"target": 2, "host_ip": "127.0.0.1"}],
                                      "restart": "unless-stopped"}},
                   "volumes": {"d": None}}
    with pytest.raises(AssertionError):
        parse_yaml_subset("a:\n  command: [pihr, serve]\n")  # not JSON: refused, not misread
