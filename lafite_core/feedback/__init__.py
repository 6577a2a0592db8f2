"""The teacher's side: feedback sources, query schedules, scene text, tools, verdict parsing, the feedback loop."""
