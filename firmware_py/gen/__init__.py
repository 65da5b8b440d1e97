"""Tables generated from the specs by `python -m protocol.codegen` (do not edit; a test fails when stale)."""
