"""Where a recording goes: a .rrd file (the default), a spawned viewer, a running viewer, or nowhere.

Every recording gets its own `rr.RecordingStream` (never the global one), so a training run and a
dataset view can be open in one process. A file sink writes `PATH` and, beside it, `PATH.json` with
the rerun-sdk version that wrote it: .rrd files are not stable across Rerun versions, and
`pyproject.toml` pins the minor version for that reason.

CLI spellings: `commandline.flags`'s table (the type `RerunFlag`), read by `parse_sink`.

With `spawn` and `connect`, a path given to `open_recording` is written too, so the file exists
whichever way the run was watched.
"""

from __future__ import annotations

import datetime
import importlib.util
import json
import logging
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb

from commandline.flags import SINK_KINDS, rerun_words

log = logging.getLogger(__name__)

RERUN_SDK_VERSION = rr.__version__
DEFAULT_VIEWER_PORT = 9876
SIDECAR_SUFFIX = ".json"
# Closing a stream waits at most this long for a viewer that never answered (Rerun's own default is
# forever); the file sink is unaffected.
FLUSH_TIMEOUT_S = 10.0


@dataclass(frozen=True)
class SinkSpec:
    kind: str
    """One of `SINK_KINDS`."""
    target: str | None = None
    """file: an explicit path (else the caller's default); connect: the viewer URL (else the default)."""

    def __post_init__(self) -> None:
        if self.kind not in SINK_KINDS:
            raise ValueError(f"SinkSpec.kind must be one of {', '.join(SINK_KINDS)}, got {self.kind!r}")
        if self.kind in ("spawn", "none") and self.target is not None:
            raise ValueError(f"SinkSpec.target must be empty for {self.kind!r}, got {self.target!r}")


def parse_sink(text: str) -> SinkSpec:
    """The sink a `--rerun` value names (`commandline.flags.rerun_words`); a one-line ValueError otherwise."""
    kind, target = rerun_words(text)
    return SinkSpec(kind, target)


class RerunSink:
    """An open recording. `stream` is None for the `none` sink; pass it to the loggers either way."""

    def __init__(self, stream: rr.RecordingStream | None, path: Path | None) -> None:
        self.stream = stream
        self.path = path
        """The .rrd file being written, if any."""

    def close(self) -> None:
        """Flush and finish every sink (the file gets its footer). Safe to call twice."""
        if self.stream is None:
            return
        stream, self.stream = self.stream, None
        try:
            stream.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except Exception as err:  # a viewer that went away must not lose the run's file
            log.warning("Rerun flush did not finish: %s", err)
        stream.disconnect()

    def __enter__(self) -> RerunSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_recording(
    application_id: str,
    sink: SinkSpec | str = "file",
    path: Path | str | None = None,
    blueprint: rrb.Blueprint | None = None,
    recording_id: str | None = None,
    name: str | None = None,
) -> RerunSink:
    """Open a recording on `sink` with `blueprint` as its default layout.

    `path` is the file to write: required for `file` (unless the spec names one), optional for `spawn`
    and `connect`. `recording_id`: give a resumed run the id of the first part, and the viewer shows
    the parts (separate files) as one recording. `name`: shown in the viewer's recording list.
    """
    spec = sink if isinstance(sink, SinkSpec) else parse_sink(sink)
    if spec.kind == "none":
        return RerunSink(None, None)
    if spec.kind == "file" and spec.target is not None:
        path = spec.target
    if spec.kind == "file" and path is None:
        raise ValueError("open_recording: the file sink needs a path")
    sinks: list = []
    if spec.kind == "spawn":
        # The viewer listens on the port; the stream connects to it like to any running viewer.
        rr.spawn(port=DEFAULT_VIEWER_PORT, connect=False)
        sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{DEFAULT_VIEWER_PORT}/proxy"))
    elif spec.kind == "connect":
        sinks.append(rr.GrpcSink(spec.target))
    file_path = None
    if path is not None:
        file_path = Path(path)
        file_path.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(file_path))
    stream = rr.RecordingStream(application_id, recording_id=recording_id)
    stream.set_sinks(*sinks)
    if blueprint is not None:
        # Active, not only default: a viewer that kept an older layout for this application id would
        # otherwise show that one until "reset blueprint".
        stream.send_blueprint(blueprint, make_active=True, make_default=True)
    if name is not None:
        stream.send_recording_name(name)
    if file_path is not None:
        write_sidecar(file_path, application_id, stream.get_recording_id())
        log.info("Rerun recording -> %s", file_path)
    return RerunSink(stream, file_path)


def sidecar_path(rrd_path: Path | str) -> Path:
    rrd_path = Path(rrd_path)
    return rrd_path.with_name(rrd_path.name + SIDECAR_SUFFIX)


def write_sidecar(rrd_path: Path, application_id: str, recording_id: str | None) -> Path:
    """`PATH.json` beside the .rrd: which rerun-sdk wrote it, and to open it with which viewer."""
    info = {
        "rerun_sdk_version": RERUN_SDK_VERSION,
        "file": Path(rrd_path).name,
        "application_id": application_id,
        "recording_id": recording_id,
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "note": f"Open with a Rerun viewer {'.'.join(RERUN_SDK_VERSION.split('.')[:2])}.x; "
        "recordings are not stable across Rerun versions (`rerun rrd migrate` may help).",
    }
    out = sidecar_path(rrd_path)
    out.write_text(json.dumps(info, indent=2) + "\n")
    return out


def read_sidecar(rrd_path: Path | str) -> dict:
    return json.loads(sidecar_path(rrd_path).read_text())


def rerun_cli() -> list[str] | None:
    """The Rerun CLI bundled with the installed rerun-sdk (same version as the SDK), else `rerun` on PATH.

    The bundled binary is called directly: `python -m rerun_cli` drops the CLI's exit status in 0.41.
    """
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        binary = Path(spec.origin).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
        if binary.is_file():
            return [str(binary)]
    found = shutil.which("rerun")
    return [found] if found else None


def verify_rrd(path: Path | str, timeout_s: float = 120.0) -> tuple[bool, str]:
    """Run `rerun rrd verify PATH`: (accepted, what the CLI said, or why it could not run).

    Accepted means exit status 0 *and* "1 file verified": the 0.41 CLI exits 0 for a file that is not
    an .rrd at all ("0 files verified without error").
    """
    cli = rerun_cli()
    if cli is None:
        return False, "the rerun CLI is not installed (pip install rerun-sdk puts it on PATH)"
    try:
        done = subprocess.run(
            [*cli, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=timeout_s, check=False
        )
    except subprocess.TimeoutExpired:
        return False, f"rerun rrd verify {path} took over {timeout_s:.0f} s"
    lines = [_strip_ansi(line) for line in (done.stdout + "\n" + done.stderr).splitlines() if line.strip()]
    verified = any(re.match(r"1 file verified without error", line) for line in lines)
    if done.returncode == 0 and verified:
        return True, "1 file verified without error."
    if done.returncode == 0:
        return False, f"rerun found no recording in {path} (0 files verified)"
    # Keep the CLI's own complaints (one per line), not its analytics banner.
    problems = [line for line in lines if str(path) in line or "rror" in line or "verified" in line]
    return False, "; ".join(problems or lines[-1:] or [f"exit status {done.returncode}"])


def _strip_ansi(text: str) -> str:
    return re.sub(r"\x1b\[[0-9;]*m", "", text).strip()
