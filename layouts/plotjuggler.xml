<?xml version="1.0" encoding="UTF-8"?>
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab tab_name="Figure 2: state" containers="1">
   <Container>
    <DockSplitter orientation="-" sizes="0.250000;0.250000;0.250000;0.250000" count="4">
     <DockArea name="wheel_angle_rad">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/twip/state/wheel_angle_rad" color="#1f77b4"/>
      </plot>
     </DockArea>
     <DockArea name="wheel_rate_rad_s">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/twip/state/wheel_rate_rad_s" color="#d62728"/>
      </plot>
     </DockArea>
     <DockArea name="pitch_rad">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/twip/state/pitch_rad" color="#1ac938"/>
      </plot>
     </DockArea>
     <DockArea name="pitch_rate_rad_s">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/twip/state/pitch_rate_rad_s" color="#ff7f0e"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="Figure 3: errors" containers="1">
   <Container>
    <DockSplitter orientation="-" sizes="0.250000;0.250000;0.250000;0.250000" count="4">
     <DockArea name="e1_rad">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/twip/control/e1_rad" color="#1f77b4"/>
      </plot>
     </DockArea>
     <DockArea name="e2_rad_s">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/twip/control/e2_rad_s" color="#d62728"/>
      </plot>
     </DockArea>
     <DockArea name="e3_rad">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/twip/control/e3_rad" color="#1ac938"/>
      </plot>
     </DockArea>
     <DockArea name="e4_rad_s">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/twip/control/e4_rad_s" color="#ff7f0e"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="Figure 4: input" containers="1">
   <Container>
    <DockSplitter orientation="-" sizes="0.250000;0.250000;0.250000;0.250000" count="4">
     <DockArea name="u_Nm">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/twip/control/u_Nm" color="#1f77b4"/>
      </plot>
     </DockArea>
     <DockArea name="u_applied_Nm">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/twip/control/u_applied_Nm" color="#d62728"/>
      </plot>
     </DockArea>
     <DockArea name="duty_left">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/twip/actuator/duty_left" color="#1ac938"/>
      </plot>
     </DockArea>
     <DockArea name="duty_right">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/twip/actuator/duty_right" color="#ff7f0e"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="sigma" containers="1">
   <Container>
    <DockSplitter orientation="-" sizes="1.000000" count="1">
     <DockArea name="sigma">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/twip/control/sigma" color="#1f77b4"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="1"/>
 <Plugins>
  <plugin ID="DataLoad MCAP"/>
 </Plugins>
</root>
