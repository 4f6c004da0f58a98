# expect: key 'job': unknown job
# expect: did you mean 'train_eval'
base: {job: train_evl}
