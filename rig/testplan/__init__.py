"""Test plans with verdicts (`rig test`), sweeps (`rig sweep`): plan, targets, engine, JUnit, report."""
