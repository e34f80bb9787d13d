"""`rig serve`: the one owner of the rig (routes, store, scheduler, job runner, auth; web/ holds the pages)."""
