train: {epohcs: 3}
