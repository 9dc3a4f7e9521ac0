"""Exports of a closed-loop run to other tools: ``sumo`` writes a SUMO configuration that
replays it in sumo-gui (``replay_script`` is the replay.py it ships)."""
