"""Playtable: a CALVIN-like MuJoCo tabletop benchmark (see ARCHITECTURE.md section 7)."""
