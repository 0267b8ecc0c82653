from pmsm.cli import main

main()
