"""Parts that more than one study script uses (the scripts live in ``scripts/studies/``)."""
