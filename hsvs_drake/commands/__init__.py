"""The `hsvs` subcommands, one module per group: `simulate` (simulate, metrics, diagram),
`studies` (sweep, budget, margins) and `track` (footage); `common` holds what they share
(exit codes, output folders, the options of the multi-run studies). `hsvs_drake.cli`
parses the arguments and dispatches to them."""
