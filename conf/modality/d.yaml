name: d
