"""The controller side's robot I/O: the Dynamixel chain client on dynamixel-sdk, ports opened by
URL, the mocap source on natnet's decoders, and WiredRobot (the run loop's view of a robot on the
wire, with the safety supervisor). Nothing here imports the emulators or the simulator."""
