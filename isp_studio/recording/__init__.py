"""Recordings: every run as one MCAP file for Foxglove, and replay of recorded frames.

- `writer.Recorder` writes a run (foxglove SDK); `layout` fixes the topics and schemas
  (docs/recording.md documents them for other tools).
- `reader.read_recording` reads a file back (`mcap`), refusing bad files with one clear line.
- `replay.Replay` re-decides the recorded frames open loop with any parameters.

This package imports `runtime` and `isp`, never viser: the studio imports it, not the reverse.
Import the submodules directly; this file imports nothing, so `isp_studio.cli` stays fast.
"""
