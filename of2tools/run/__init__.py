"""Running one trial: its spec and lifecycle over the services, the in-process engine, health probes, gains files."""
