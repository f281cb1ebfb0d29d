"""The YAML configs: the reader that names the file and key of every problem (`file`), and the run config's
schema (`run`); the learn block's lives with learning (`p3dx_hil.learning.session`)."""
