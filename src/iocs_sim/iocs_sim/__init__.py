"""iocs_sim."""
