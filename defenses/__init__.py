"""Built-in defenses (protocol §5). Each wraps a WAM's query and is itself a WAM."""
