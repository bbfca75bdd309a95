"""Built-in detectors (SPEC §6). Each scores every replan; higher means more suspicious."""
