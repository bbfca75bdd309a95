"""The core's code version: in every store key, so results of another code never mix with this one's.

Bump it with any change to the core that alters a number (simulation, rendering, WAM inference, the closed loop, the
attack base). Each attack, defense and detector carries its own ``revision`` for changes of its own numbers, and a
third-party plugin also its distribution version and ``identity()`` (``provenance``); the golden-episode test fails
when a bump is forgotten.
Kept in its own module so that validating a submission imports no simulator or model code; the CLI reads
``VERIFY_SAMPLE`` from here for the same reason (its options are built before any error handler runs).
"""

CODE_VERSION = "0.3.0"

VERIFY_SAMPLE = 10
"""Episodes of each entry that publishing re-runs to verify what the entry states (``badwam_bench.publishing.verify``)."""
