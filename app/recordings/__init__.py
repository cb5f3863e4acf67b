"""Recordings: every execution as an MCAP file in the data directory (app.recordings.recorder),
readable by Foxglove without plugins (JSON schemas, app.recordings.schemas), listed and
exported to CSV by ``python -m app.recordings`` (app.recordings.store)."""
