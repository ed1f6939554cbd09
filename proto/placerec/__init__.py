"""The placerec.v1 protocol: package of the .proto file and its generated stubs."""
