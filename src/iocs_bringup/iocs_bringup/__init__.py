"""iocs_bringup."""
