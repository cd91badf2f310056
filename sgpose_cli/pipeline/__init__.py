"""What each step command does, as plain functions with no CLI code: resolve the checked
config, build the step engine's units, run them and say what came out. The click commands in
`cli/` parse options, call one of these and print; scoring against GT meshes (`metrics/`) is
wired in here, outside the CAD-free library packages."""
