<?xml version="1.0" encoding="utf-8"?>
<annotations>
  <version>1.1</version>
  <meta>
    <task>
      <id>42</id>
      <name>run07 left camera</name>
      <size>12</size>
      <mode>interpolation</mode>
      <overlap>5</overlap>
      <bugtracker></bugtracker>
      <created>2026-03-02 09:12:44.118921+00:00</created>
      <updated>2026-03-02 10:01:03.553129+00:00</updated>
      <subset>default</subset>
      <start_frame>0</start_frame>
      <stop_frame>11</stop_frame>
      <frame_filter></frame_filter>
      <segments>
        <segment>
          <id>97</id>
          <start>0</start>
          <stop>11</stop>
          <url>http://localhost:8080/api/jobs/97</url>
        </segment>
      </segments>
      <owner><username>annotator</username><email></email></owner>
      <assignee></assignee>
      <labels>
        <label>
          <name>bark</name>
          <color>#fa3253</color>
          <type>rectangle</type>
          <attributes>
            <attribute>
              <name>burning</name>
              <mutable>True</mutable>
              <input_type>checkbox</input_type>
              <default_value>true</default_value>
              <values>true
false</values>
            </attribute>
          </attributes>
        </label>
        <label><name>ember</name><color>#33ddff</color><type>rectangle</type>
          <attributes></attributes></label>
      </labels>
      <original_size>
        <width>2688</width>
        <height>1520</height>
      </original_size>
    </task>
    <dumped>2026-03-02 10:05:12.730201+00:00</dumped>
    <source>left.mp4</source>
  </meta>
  <track id="0" label="bark" source="manual">
    <box frame="0" keyframe="1" outside="0" occluded="0" xtl="100.50" ytl="200.50" xbr="140.50" ybr="230.50" z_order="0">
      <attribute name="burning">true</attribute>
    </box>
    <box frame="1" keyframe="0" outside="0" occluded="0" xtl="105.50" ytl="203.00" xbr="145.50" ybr="235.50" z_order="0">
      <attribute name="burning">true</attribute>
    </box>
    <box frame="2" keyframe="0" outside="0" occluded="0" xtl="110.50" ytl="205.50" xbr="150.50" ybr="240.50" z_order="0">
      <attribute name="burning">true</attribute>
    </box>
    <box frame="3" keyframe="0" outside="0" occluded="0" xtl="115.50" ytl="208.00" xbr="155.50" ybr="245.50" z_order="0">
      <attribute name="burning">true</attribute>
    </box>
    <box frame="4" keyframe="1" outside="0" occluded="1" xtl="120.50" ytl="210.50" xbr="160.50" ybr="250.50" z_order="0">
      <attribute name="burning">true</attribute>
    </box>
    <box frame="5" keyframe="0" outside="0" occluded="1" xtl="120.50" ytl="210.50" xbr="160.50" ybr="250.50" z_order="0">
      <attribute name="burning">true</attribute>
    </box>
    <box frame="6" keyframe="1" outside="1" occluded="1" xtl="120.50" ytl="210.50" xbr="160.50" ybr="250.50" z_order="0">
      <attribute name="burning">true</attribute>
    </box>
    <box frame="9" keyframe="1" outside="0" occluded="0" xtl="300.50" ytl="400.50" xbr="330.50" ybr="420.50" z_order="0">
      <attribute name="burning">false</attribute>
    </box>
    <box frame="10" keyframe="0" outside="0" occluded="0" xtl="300.50" ytl="400.50" xbr="330.50" ybr="420.50" z_order="0">
      <attribute name="burning">false</attribute>
    </box>
    <box frame="11" keyframe="0" outside="0" occluded="0" xtl="300.50" ytl="400.50" xbr="330.50" ybr="420.50" z_order="0">
      <attribute name="burning">false</attribute>
    </box>
  </track>
  <track id="1" label="ember" source="manual">
    <box frame="3" keyframe="1" outside="0" occluded="0" xtl="10.00" ytl="10.00" xbr="14.00" ybr="14.00" z_order="0">
    </box>
    <box frame="4" keyframe="1" outside="1" occluded="0" xtl="10.00" ytl="10.00" xbr="14.00" ybr="14.00" z_order="0">
    </box>
  </track>
</annotations>
