"""Screenshots of Rerun's native viewer, run headless (no window, no display): what a person sees
in each tab of a recording, for tests and for looking at a change without a desktop.

The viewer renders through Vulkan; on a machine without a GPU that is Mesa's lavapipe
(Debian `mesa-vulkan-drivers`). `vulkan_driver()` says whether one is installed, so callers can
skip with that reason instead of letting the viewer abort.
"""

from __future__ import annotations

import glob
import subprocess
import time
from pathlib import Path

from mscv_viz.errors import MscvError
from mscv_viz.sinks.rerun_sink import RerunSink, build_blueprint, pick_port, rerun_cli, stop_process

ICD_FOLDERS = ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d")


def vulkan_driver() -> str | None:
    """Path of an installed Vulkan driver manifest (lavapipe first), else None."""
    found = sorted(p for folder in ICD_FOLDERS for p in glob.glob(f"{folder}/*.json"))
    lavapipe = [p for p in found if "lvp" in Path(p).name]
    return (lavapipe or found or [None])[0]


class HeadlessViewer:
    """`rerun --headless` on a free local port, with a `ViewerClient` to drive it (context manager)."""

    def __init__(self, size: tuple[int, int] = (1600, 1000)):
        from rerun.experimental import ViewerClient

        if vulkan_driver() is None:
            raise MscvError(
                "no Vulkan driver: apt-get install mesa-vulkan-drivers (Mesa's lavapipe renders on the CPU)"
            )
        self.port = pick_port("127.0.0.1", 0, "the headless Rerun viewer")
        cmd = [rerun_cli(), "--headless", "--hide-welcome-screen", "--port", str(self.port)]
        cmd += ["--window-size", f"{size[0]}x{size[1]}"]
        self.process = subprocess.Popen(
            cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        self.url = f"rerun+http://127.0.0.1:{self.port}/proxy"
        deadline = time.monotonic() + 30
        while True:
            try:
                self.client = ViewerClient.connect(self.url)
                self.client.get_state()
                break
            except Exception:  # not listening yet
                if self.process.poll() is not None or time.monotonic() > deadline:
                    self.close()
                    raise MscvError(
                        f"the headless Rerun viewer did not start (exit code {self.process.poll()})"
                    ) from None
                time.sleep(0.3)

    def screenshot(self, path: Path, tries: int = 3) -> Path:
        """Save what the viewer shows now as PNG (retried: lavapipe's first frames can time out)."""
        for attempt in range(tries):
            try:
                self.client.save_screenshot(str(path))
                return path
            except TimeoutError:
                if attempt == tries - 1:
                    raise
        return path

    def close(self) -> None:
        stop_process(self.process, timeout_s=10.0)

    def __enter__(self) -> HeadlessViewer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def screenshot_tabs(viewer: HeadlessViewer, frames, folder: Path, settle_s: float = 2.0) -> list[Path]:
    """Log `frames` to the viewer, then make each top-level tab of the default blueprint active in
    turn and save it as `folder/<index>-<tab name>.png`. Returns the paths."""
    folder.mkdir(parents=True, exist_ok=True)
    sink = RerunSink(grpc_url=viewer.url, recording_id="screenshots")
    for i, frame in enumerate(frames):
        sink.log_frame(i, frame)
    sink.rec.flush()
    tabs = build_blueprint(frames[0]).root_container
    paths = []
    for index, tab in enumerate(tabs.contents):
        blueprint = build_blueprint(frames[0], active_tab=index)
        sink.rec.send_blueprint(blueprint, make_active=True)
        time.sleep(settle_s)
        name = "".join(c if c.isalnum() else "-" for c in (tab.name or f"tab{index}")).strip("-").lower()
        paths.append(viewer.screenshot(folder / f"{index}-{name}.png"))
    sink.abort()
    return paths
