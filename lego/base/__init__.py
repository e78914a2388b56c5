"""Ground floor: errors and their exit codes, paths, atomic writes, view counts, config (the facts), worker and progress hygiene."""
