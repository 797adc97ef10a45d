"""iocs_agent."""
