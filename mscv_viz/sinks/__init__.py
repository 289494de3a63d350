"""Where a pair's record goes: every output implements `Sink` (log one item, close), and the
app builds a list of them and loops (`app.run_app`): adding an output is one class and one line.

| sink | log(index, item) | close() |
|---|---|---|
| `rerun_sink.RerunFiles` | every stage to the .rrd (and a gRPC server) | finalises the file(s), returns them |
| `open3d_sink.PlyFiles` | the cleaned cloud as PLY | - |
| `share.ShareFolders` | the shared folder (scene, recording, pictures) | - |
| `viser_sink.ViserSessions` | the first item is what each browser tab shows first | - (serving goes on) |
| `comparison_views.ComparisonRerunSink` | both records and their comparison | finalises the file |
"""

from __future__ import annotations

from typing import Protocol


class Sink(Protocol):
    def log(self, index: int, item) -> None:
        """Send pair `index`'s record (a FrameDiagnostics, or a FrameComparison under --compare)."""

    def close(self) -> object:
        """Finish what was written; returns what was made (paths), if anything."""
