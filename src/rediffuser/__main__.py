from rediffuser._entry import main

main()
