"""The commands that work on a video, image folder, MCAP log or bag directly (argparse, not Hydra apps):
`bootstap track`, `bootstap track-report` and `bootstap label`."""
