from placemine.cli import main

main()
