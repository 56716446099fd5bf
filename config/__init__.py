"""The project's config directory, shipped in the wheel as the package ``hydrotrack_config`` (see
setup.py) so an installed machine has the default configs, EDS files and systemd files; read them
through ``daemon.config_locate``, never by a path relative to the source tree."""
