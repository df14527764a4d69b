from activelo_dist.cli import main

main()
