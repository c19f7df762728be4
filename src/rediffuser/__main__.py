from rediffuser.cli import main

main()
