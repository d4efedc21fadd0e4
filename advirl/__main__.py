from advirl.app import main

main()
