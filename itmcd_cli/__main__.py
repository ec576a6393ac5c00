from itmcd_cli.cli import main

main()
