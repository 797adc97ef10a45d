"""iocs_vision: camera frames -> marker detection -> poses of every agent (metres, world frame)."""
