"""The HTTP API: one router per resource, dependencies in deps.py, error mapping in errors.py."""
