"""Controller studies behind docs/math.md and docs/results.md: `python -m campaign.studies.X`."""
