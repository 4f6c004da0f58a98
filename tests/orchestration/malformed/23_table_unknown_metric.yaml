# expect: key 'table.metrics': not a metric of this sweep
# expect: did you mean 'epdms'
metrics: [{name: epdms}]
table: {metrics: [edpms]}
