"""`rig commission CONFIG STEP|all`: from "wired up" to "tracking", through the ordinary loop and safety."""
