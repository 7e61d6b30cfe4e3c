"""tools: flight-log readers, manoeuvre finder, replay and comparison."""
