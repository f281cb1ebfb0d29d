"""From a config to a running experiment: the embedded emulators started, the robots connected, the loop's
parts built and composed, everything taken down on every path."""
