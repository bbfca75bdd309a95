"""Built-in detectors (protocol §6). Each scores every replan; higher means more suspicious."""
