"""Run recordings for viewers: ``run.mcap`` (:mod:`snake_hil.recording.mcap_run`), written by a
recorder process beside the run (:mod:`snake_hil.recording.recorder`), and the decoded Dynamixel
packets in it (:mod:`snake_hil.recording.packets`)."""
